"""What a person reads of a validation: cause lines, the shading line, JSON, EXR layers and
heatmaps (the terminal's tables are the CLI's).

Kept apart from `validate` so the numbers can be computed (and tested) without drawing.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nmcompare.checks.validate import SHADING_TOLERANCE, AngleStats, ModeReport, ValidationReport
from nmcompare.core.signals import import_held
from nmcompare.io import exr
from nmcompare.io.outputs import atomic_write
from nmcompare.io.preview import normals_to_rgb

HEATMAP_MAX_HEIGHT_IN = 40.0  # inches at 100 dpi: the heatmap page is at most 4060 px tall
HEATMAP_MAX_DEG = 10.0  # colour scale of the angle heatmaps, clipped above


WORST_ISLANDS = 5  # islands listed per mode on the terminal without --verbose
MIRRORED = " (mirrored)"  # suffix of a mirrored island's name (see validate.validate)
STATS_HEAD = ["pixels", "mean°", "p95°", "p99°", "max°"]


def cause_groups(r: ModeReport) -> list[tuple[int, int, str]]:
    """(islands, of which mirrored, cause) per likely cause, the most common first."""
    groups: dict[str, list[int]] = {}
    for island, cause in r.diagnosis.items():
        group = groups.setdefault(cause, [0, 0])
        group[0] += 1
        group[1] += island.endswith(MIRRORED)
    return sorted(
        ((n, mirrored, cause) for cause, (n, mirrored) in groups.items()), key=lambda g: -g[0]
    )


def cause_line(islands: int, mirrored: int, cause: str) -> str:
    """'20 mirrored islands: green flipped: ...', '3 islands (1 mirrored): ...'."""
    plural = "s" if islands != 1 else ""
    if mirrored == islands:
        return f"{islands} mirrored island{plural}: {cause}"
    if mirrored:
        return f"{islands} island{plural} ({mirrored} mirrored): {cause}"
    return f"{islands} island{plural}: {cause}"


def worst_islands(r: ModeReport, count: int = WORST_ISLANDS) -> list[tuple[str, AngleStats]]:
    """The `count` islands with the largest p99 angle (islands with compared pixels)."""
    seen = [(name, s) for name, s in r.per_island.items() if s.pixels]
    return sorted(seen, key=lambda item: -item[1].p99)[:count]


def short_cause(cause: str) -> str:
    return cause.split(":")[0]


def diagnosis_lines(report: ValidationReport) -> list[str]:
    """One line per disagreeing island: the mistake that, undone, makes it agree."""
    return [
        f"{mode} / {island}: {cause}"
        for mode, r in report.modes.items()
        for island, cause in r.diagnosis.items()
    ]


def shading_line(report: ValidationReport) -> str:
    s = report.shading
    if s is None:
        return (
            "shading check: skipped (needs tbn, a single convex object, since the raster "
            "casts no shadows, and a point or directional light)"
        )
    verdict = "agrees" if s.agrees else "DISAGREES"
    return (
        f"shading check (tbn direct light vs raster Lambert, {s.lights}; error of n.l): "
        f"max {s.max_relative:.2e}, p99 {s.p99_relative:.2e} over {s.pixels} interior pixels: "
        f"{verdict} (tolerance {SHADING_TOLERANCE:g} on the max)"
    )


def to_json(report: ValidationReport) -> str:
    return json.dumps(report.to_json(), indent=2)


def write_validation_exr(path: Path, report: ValidationReport) -> Path:
    return exr.write_layers(path, *validation_layers(report))


def validation_layers(report: ValidationReport) -> tuple[dict[str, np.ndarray], dict]:
    """Channels and header of `<name>.validate.exr`."""
    channels = {}
    for mode, angle in report.angle_images.items():
        channels[f"{mode}.angle_error"] = angle
    for name, normal in report.normal_images.items():
        for i, c in enumerate("XYZ"):
            channels[f"{name}.normal.{c}"] = normal[..., i]
    channels["compared"] = report.compared.astype(np.float32)
    meta = {
        "tolerance_deg": float(report.tolerance),
        "report": json.dumps(report.to_json()),
        "angles": "degrees between each mode's mapped normal (before the below-surface "
        "policy) and the raster reference; 0 where not compared",
    }
    return channels, meta


def write_heatmap(path: Path, report: ValidationReport, mode: str) -> Path:
    return atomic_write(path, lambda temp: save_heatmap(temp, report, mode))


def save_heatmap(path: str | Path, report: ValidationReport, mode: str) -> None:
    """Raster normal | path-traced normal | angle heatmap with a colour bar, one PNG."""
    matplotlib = import_held("matplotlib")  # held: a half-made import breaks later ones
    matplotlib.use("Agg")
    plt = import_held("matplotlib.pyplot")

    r = report.modes[mode]
    h, w = report.compared.shape
    # The page follows the image's shape, within bounds: a 16 x 16384 image would otherwise
    # ask matplotlib for a figure 450,000 pixels tall (gigabytes of float64 resampling).
    height = min(max(4.4 * h / w, 1.0), HEATMAP_MAX_HEIGHT_IN) + 0.6
    fig, axes = plt.subplots(1, 3, figsize=(12, height), dpi=100)
    panels = [
        ("raster reference normal", normals_to_rgb(report.normal_images["raster"])),
        (f"{mode} normal (path traced)", normals_to_rgb(report.normal_images[mode])),
    ]
    for ax, (title, image) in zip(axes, panels, strict=False):
        ax.imshow(image)
        ax.set_title(title, fontsize=10)
    angle = np.where(report.compared, report.angle_images[mode], np.nan)
    cmap = matplotlib.colormaps["magma"].with_extremes(bad="#808080")  # grey: not compared
    im = axes[2].imshow(angle, cmap=cmap, vmin=0.0, vmax=HEATMAP_MAX_DEG)
    axes[2].set_title(
        f"angle error: p99 {r.overall.p99:.3f}°, max {r.overall.max:.3f}°", fontsize=10
    )
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    bar = fig.colorbar(im, ax=axes[2], fraction=0.046, pad=0.04)
    bar.set_label(f"degrees (clipped at {HEATMAP_MAX_DEG:g})")
    verdict = "agrees" if r.agrees else "DISAGREES"
    fig.suptitle(f"{report.scene} / {mode}: {verdict} (tolerance {report.tolerance}° on p99)")
    fig.tight_layout()
    try:
        fig.savefig(path, format="png")
    finally:
        plt.close(fig)
