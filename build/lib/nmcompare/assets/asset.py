"""One mesh file validated with no scene file: its own materials, an automatic camera,
views all around, statistics per UV island merged across views, and coverage.

`config_for_asset` writes the scene a person would have written (one object per part of
the file, `albedo: material`, `camera: auto`, the default light rig) as YAML text and reads
it with `config.parse_config`, so render, validate, budget and outputs take exactly the
path a YAML scene takes. `validate_asset` runs `validate.validate` once per view and merges
the per-pixel angles per (primitive, UV island) across views.

Coverage, stated once: a triangle is *seen* when at least one pixel centre that both
renderers agree lands on it (a compared pixel) falls on it in at least one view; an island's
area seen is the world area of its seen triangles over its whole area. An island is
*checked* when its compared pixels over all views number at least `MIN_ISLAND_PIXELS`;
one that is not is "unchecked", never "agrees". Cost: linear in pixels x views plus
triangles (np.bincount), one sort of the compared pixels per mode for the percentiles.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from nmcompare.checks.validate import DEFAULT_TOLERANCE, AngleStats, uv_islands, validate
from nmcompare.core import budget
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import NORMAL_CONVENTIONS
from nmcompare.core.errors import UserError
from nmcompare.io import materials, outputs
from nmcompare.io.materials import ASSET_SUFFIXES, read_parts
from nmcompare.modes import TANGENT_MODES
from nmcompare.scene.config import MATERIAL, TANGENT_METHODS, SceneConfig, load_config, parse_config
from nmcompare.scene.framing import framed, view_directions
from nmcompare.scene.prepare import prepare_objects

MIN_ISLAND_PIXELS = 16
"""Compared pixels (over all views) an island needs to be checked: a p99 of fewer is noise."""
DEFAULT_MODES = ("mitsuba", "tbn")
DEFAULT_LIGHTS = (
    {"type": "directional", "direction": [-0.4, -1.0, -0.6], "irradiance": [2.5, 2.5, 2.5]},
    {"type": "directional", "direction": [0.6, 0.4, 0.7], "irradiance": [0.6, 0.6, 0.6]},
    {"type": "constant", "radiance": [0.1, 0.1, 0.1]},
)
"""The default rig: a key light from above, a fill from below and behind, a dim sky; fixed
in the world, so every view of one model is lit alike."""


@dataclass(frozen=True)
class AssetOptions:
    views: int | None = None  # None: the rig of 6 axes + 8 diagonals (14)
    tangents: str | None = None  # None: 'supplied' if the file has TANGENT, else 'mikktspace'
    normal_convention: str | None = None  # OBJ only; glTF is always OpenGL
    tolerance: float = DEFAULT_TOLERANCE
    size: int = 256  # pixels per side of each view
    modes: tuple[str, ...] = DEFAULT_MODES  # tangent-space modes validated
    spp: int = 16  # samples per pixel for `nmcompare render model.glb`
    view: tuple[float, float, float] | None = None  # render's camera direction (None: default)


def is_asset(path) -> bool:
    return Path(path).suffix.lower() in ASSET_SUFFIXES


def check_options(path: Path, options: AssetOptions) -> None:
    if options.tangents is not None and options.tangents not in TANGENT_METHODS:
        raise UserError(
            f"--tangents {options.tangents} is not valid (for {path}); use one of "
            f"{', '.join(TANGENT_METHODS)}."
        )
    if options.normal_convention is not None:
        if options.normal_convention not in NORMAL_CONVENTIONS:
            raise UserError(
                f"--normal-convention {options.normal_convention} is not valid (for {path}); "
                f"use one of {', '.join(NORMAL_CONVENTIONS)}."
            )
        if path.suffix.lower() != ".obj" and options.normal_convention != "opengl":
            raise UserError(
                f"--normal-convention {options.normal_convention}: {path} is glTF, whose "
                "normal maps are OpenGL by definition; drop the flag (it is for OBJ files)."
            )

    if not options.modes or any(m not in TANGENT_MODES for m in options.modes):
        raise UserError(
            f"modes {list(options.modes)} are not valid (for {path}); validate compares the "
            f"tangent-space modes {', '.join(TANGENT_MODES)}, each at most once."
        )
    if len(set(options.modes)) != len(options.modes):
        raise UserError(f"modes {list(options.modes)} list a mode twice (for {path}).")
    if options.views is not None and not 1 <= options.views <= 1000:
        raise UserError(f"--views {options.views} is not valid (for {path}); use 1 to 1000.")
    if not 1 <= options.size <= 16384:
        raise UserError(f"the view size {options.size} is not valid; use 1 to 16384 pixels.")


def config_for_asset(path: Path, options: AssetOptions = AssetOptions()) -> SceneConfig:
    """The scene config a mesh file implies (see the module docstring); its YAML text is
    `config.text` (and goes into the EXR header like a scene file's)."""

    path = Path(path)
    check_options(path, options)
    if not is_asset(path):
        raise UserError(
            f"{path}: not a mesh file nmcompare reads materials from; use "
            f"{', '.join(ASSET_SUFFIXES)}."
        )
    if not path.is_file():
        raise UserError(f"{path}: no such mesh file (resolved to {path.resolve()}); fix the path.")
    parts = materials.read_parts(path, str(path))
    if not parts:
        raise UserError(f"{path}: the file has no triangles to validate; export its faces.")
    tangents = options.tangents or (
        "supplied" if all(p.has_tangents for p in parts) else "mikktspace"
    )
    objects = []
    for p in parts:
        obj = {"mesh": path.name, "part": p.part}
        if p.albedo_texture:
            obj.update(albedo=MATERIAL, albedo_factor=list(p.albedo_factor))
        else:
            obj["albedo"] = list(p.albedo_factor)
        if p.normal_texture:
            obj.update(normal_map=MATERIAL, normal_scale=p.normal_scale)
            obj["normal_convention"] = options.normal_convention or p.convention
        obj["tangents"] = tangents
        objects.append(obj)
    camera = {"auto": True, "width": options.size, "height": options.size}
    if options.view is not None:
        camera["view"] = list(options.view)
    scene = {
        "name": re.sub(r"[^A-Za-z0-9_.-]", "_", path.name)[:200].lstrip(".") or "asset",
        "camera": camera,
        "render": {"spp": options.spp},
        "objects": objects,
        "lights": [dict(light) for light in DEFAULT_LIGHTS],
    }
    body = yaml.safe_dump(scene, sort_keys=False, default_flow_style=None)
    text = f"# scene nmcompare made for {path.name}\n" + body
    return parse_config(text, path)


def load_scene(path, options: AssetOptions = AssetOptions()) -> SceneConfig:
    """A scene from a YAML file, a mesh file or a packaged scene's name.

    Parameters
    ----------
    path : str or Path
        A scene YAML file; a mesh file (.gltf, .glb, .obj: its own materials, an automatic
        camera, the default light rig); or the name of a packaged scene (`cube`,
        `mirrored`, `hard/degenerate_uv`, see `nmcompare.data`).
    options : AssetOptions
        For mesh files: views, tangents, normal convention, tolerance, size, modes, spp.

    Returns
    -------
    SceneConfig
        The validated scene; every problem in it is one `UserError` sentence.
    """

    return config_for_asset(Path(path), options) if is_asset(path) else load_config(path)


def part_materials(config: SceneConfig) -> list:
    return read_parts(config.path, str(config.path))


def validate_asset(path: Path, out_dir: Path, options: AssetOptions = AssetOptions()) -> dict:
    """Validate one mesh file and write OUT/<name>.asset.json (committed as one set).

    Parameters
    ----------
    path : str or Path
        A .gltf, .glb or .obj file.
    out_dir : str or Path
        The output folder.
    options : AssetOptions
        Views, tangents, normal convention, tolerance, size and modes.

    Returns
    -------
    dict
        The asset's summary row (plain JSON types): its verdict, worst island and coverage.
    """
    return validate_and_write(Path(path), Path(out_dir), options)[0]


def validate_and_write(path: Path, out_dir, options: AssetOptions, holder=None):
    """(row, detail, written paths); `holder.outputs` is set to the OutputSet (the CLI's
    signal handling reads it)."""

    out_dir = outputs.ensure_output_dir(out_dir)
    config = config_for_asset(path, options)
    name = f"{config.scene.name}.asset.json"
    outputs.check_targets(out_dir, [name])  # before minutes of work
    with outputs.output_lock(out_dir), outputs.OutputSet(out_dir) as outs:
        if holder is not None:
            holder.outputs = outs
        row, detail = check_asset(path, options)
        text = json.dumps({**row, **detail}, indent=1)
        outs.stage(name, lambda temp: Path(temp).write_text(text))
        written = outs.commit()
    return row, detail, written


# ------------------------------------------------------------------------------- CLI


def check_asset(path: Path, options: AssetOptions = AssetOptions()) -> tuple[dict, dict]:
    """(summary row, detail: per-island and per-view figures), nothing written."""

    start = time.perf_counter()
    config = config_for_asset(path, options)
    parts = part_materials(config)
    objects = prepare_objects(config)
    modes = list(options.modes)
    job = budget.estimate_job(config, modes, 1, objects, validate=True)
    budget.check_fits(job, str(path))
    load_mitsuba(config.scene.render.variant)
    islands = [
        uv_islands(o.mesh.positions, o.mesh.normals, o.mesh.uvs, o.mesh.faces) for o in objects
    ]
    counts = [int(island.max()) + 1 for island, _ in islands]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    seen = [np.zeros(len(o.mesh.faces), bool) for o in objects]
    angles = {m: [] for m in modes}  # per view: (global island key, angle) of compared px
    causes: dict[tuple[str, int], tuple[int, str]] = {}  # (mode, key) -> (pixels, cause)
    views = []
    points = [o.mesh.positions for o in objects]
    cache: dict = {}  # vertex buffers, Mitsuba scene and BSDFs: built once for every view
    for direction in view_directions(options.views):
        camera = framed(
            config.scene.camera.model_copy(update={"view": direction}), points, str(path)
        )
        one = SceneConfig(config.scene.model_copy(update={"camera": camera}), config.path, "")
        report = validate(
            one, objects, modes=modes, tolerance=options.tolerance, shading_check=False,
            islands=islands, cache=cache,
        )  # fmt: skip
        ids = report.pixel_ids
        mask = ids["object"] >= 0
        obj, prim, isl = ids["object"][mask], ids["prim"][mask], ids["island"][mask]
        for k in range(len(objects)):
            hit = np.bincount(prim[obj == k], minlength=len(seen[k])) > 0
            seen[k] |= hit
        key = offsets[obj] + isl
        for mode in modes:
            angles[mode].append((key, report.angle_images[mode][mask]))
            for name, cause in report.modes[mode].diagnosis.items():
                k, i = (int(x) for x in re.findall(r"\d+", name)[:2])
                g = int(offsets[k] + i)
                pixels = report.modes[mode].per_island[name].pixels
                if pixels > causes.get((mode, g), (0, ""))[0]:
                    causes[(mode, g)] = (pixels, cause)
        views.append(
            {
                "view": list(direction),
                "compared_px": int(mask.sum()),
                **{f"{m}_p99_deg": report.modes[m].overall.p99 for m in modes},
            }
        )
    island_rows = _merge(objects, parts, islands, offsets, seen, angles, causes, options)
    row = _summary(path, objects, parts, island_rows, seen, time.perf_counter() - start)
    detail = {
        "scene": config.scene.name,
        "tolerance_deg": options.tolerance,
        "modes": modes,
        "min_island_px": MIN_ISLAND_PIXELS,
        "coverage_rule": "a triangle is seen when a compared pixel centre falls on it in some "
        "view; an island is checked with at least min_island_px compared pixels",
        "options": asdict(options),
        "views": views,
        "islands": island_rows,
    }
    return row, detail


def _merge(objects, parts, islands, offsets, seen, angles, causes, options) -> list[dict]:
    """Per-island rows: angle statistics over every view's compared pixels, area seen."""
    total = int(offsets[-1])
    area_all, area_seen = np.zeros(total), np.zeros(total)
    for k, o in enumerate(objects):
        p = o.mesh.positions[o.mesh.faces]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        key = offsets[k] + islands[k][0]
        area_all += np.bincount(key, area, minlength=total)
        area_seen += np.bincount(key[seen[k]], area[seen[k]], minlength=total)
    stats: dict[str, list[AngleStats]] = {}
    for mode, chunks in angles.items():
        key = np.concatenate([c[0] for c in chunks]) if chunks else np.zeros(0, np.int64)
        value = np.concatenate([c[1] for c in chunks]) if chunks else np.zeros(0, np.float32)
        order = np.argsort(key, kind="stable")
        value = value[order]
        ends = np.cumsum(np.bincount(key, minlength=total))
        starts = ends - np.bincount(key, minlength=total)
        stats[mode] = [
            AngleStats.of(value[s:e], options.tolerance) for s, e in zip(starts, ends, strict=True)
        ]
    rows = []
    for k, o in enumerate(objects):
        for i in range(int(offsets[k + 1] - offsets[k])):
            g = int(offsets[k] + i)
            pixels = stats[next(iter(stats))][g].pixels if stats else 0
            checked = pixels >= MIN_ISLAND_PIXELS
            per_mode = {}
            status = "unchecked" if not checked else "agrees"
            for mode in stats:
                s = stats[mode][g]
                agrees = s.p99 <= options.tolerance
                if checked and not agrees:
                    status = "disagrees"
                cause = causes.get((mode, g), (0, None))[1] if checked and not agrees else None
                if checked and not agrees and cause is None:
                    cause = "over tolerance only when the views are merged"
                per_mode[mode] = {**asdict(s), "cause": cause}
            rows.append(
                {
                    "primitive": k,
                    "part": parts[k].label,
                    "material": parts[k].material,
                    "island": i,
                    "mirrored": bool(islands[k][1][i] < 0),
                    "normal_map": o.normal_map is not None,
                    "pixels": int(pixels),
                    "area_seen": float(area_seen[g] / area_all[g]) if area_all[g] > 0 else 0.0,
                    "status": status if o.normal_map is not None else "not checked",
                    "modes": per_mode,
                }
            )
    return rows


def _summary(path, objects, parts, island_rows, seen, seconds) -> dict:
    mapped = [r for r in island_rows if r["normal_map"]]
    statuses = {r["status"] for r in mapped}
    verdict = (
        "disagrees"
        if "disagrees" in statuses
        else "unchecked"
        if not mapped or "unchecked" in statuses
        else "agrees"
    )
    worst = None
    for r in mapped:
        if r["status"] == "unchecked":
            continue
        for mode, s in r["modes"].items():
            if worst is None or s["p99"] > worst["p99_deg"]:
                worst = {
                    "primitive": r["primitive"],
                    "material": r["material"],
                    "island": r["island"],
                    "cause": s["cause"] or "within tolerance",
                    "p99_deg": float(s["p99"]),
                    "mode": mode,
                }
    triangles = sum(len(s) for s in seen)
    return {
        "asset": str(path),
        "primitives": len(objects),
        "islands": len(mapped),
        "verdict": verdict,
        "worst": worst,
        "coverage": {
            "triangles": float(sum(int(s.sum()) for s in seen) / triangles) if triangles else 0.0,
            "islands_seen": sum(r["status"] != "unchecked" for r in mapped),
            "islands_unchecked": sum(r["status"] == "unchecked" for r in mapped),
        },
        "not_checked": [parts[k].label for k, o in enumerate(objects) if o.normal_map is None],
        "seconds": float(seconds),
        "error": None,
    }
