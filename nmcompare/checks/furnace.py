"""White furnace: where each shading mode gains or loses energy.

An albedo-1 cube inside a uniform environment of radiance 1, seen from `scenes/cube.yaml`'s
camera. Every path that leaves the cube carries radiance 1, so a pixel's value is the
mean weight of the BSDF's sampled paths: exactly 1 for a BSDF that conserves energy.

Full depth on a lone convex object is one bounce: a direction with dot(n_g, w) > 0 leaves
the cube and never returns (`nmcompare.rendering.plan`), one with dot(n_g, w) <= 0 enters the cube,
whose one-sided diffuse inside is black. Each row names its estimator (`FurnaceRow`):

- `furnace` (`FurnaceIntegrator`): BSDF sampling alone, the sample weights;
- `light` (`LightSamplingIntegrator`): light sampling alone, an environment sample
  weighted by `bsdf.eval` over the environment's pdf;
- `auto` / `full`: the scene as `--plan auto` / `--plan full` renders it (the convex
  integrator, or Mitsuba's `path`), MIS of both strategies where the BSDF has no closed
  form.

A BSDF whose `sample`, `eval` and `pdf` describe one BSDF gives the same value under all
four; one whose `eval` misses part of what `sample` returns does not.

Expected values (`expected_pixel`), per pixel, from the mode's shading normal n (after
its below-surface policy) at the pixel centre, with cos(theta) = n . n_g:

- `flat`, `microfacet`: 1 (microfacet: a Lambertian of albedo rho c / (1 - rho (1 - c)),
  1 for rho = 1, whatever the map; `nmcompare.modes.microfacet`).
- `tbn`, `no_tangent`, `mitsuba` (no shadowing): a cosine lobe around n cut at the
  geometric surface: (1 + cos theta) / 2. The view enters only through the policy:
  `tbn` bends n toward a grazing viewer, Mitsuba flips the tilt of a normal facing away.
- `mitsuba` with `use_shadowing_function`: the cut lobe weighted by Conty Estevez et al.'s
  G(w) = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta_w)), alpha^2 = min(0.125 tan^2 theta, 1),
  theta_w the angle between w and n_g (measured: the angle to n gives 0.667 where
  Mitsuba renders 0.567 at a 60 degree tilt), integrated numerically (`cut_lobe_albedo`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import yaml

from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import encode_normals
from nmcompare.core.signals import import_held
from nmcompare.data import SCENES, TEXTURES
from nmcompare.io.outputs import deferred_signals
from nmcompare.rendering.convex_integrator import convex_integrator
from nmcompare.rendering.plan import make_plan
from nmcompare.rendering.renderer import mode_normals
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import parse_config
from nmcompare.scene.prepare import prepare_objects

TILT_DEG = 60.0
CUBE_NORMAL = str(TEXTURES / "cube_normal.png")


def furnace_config(normal_map, width: int = 64, spp: int = 16, shadowing: bool = False):
    """The furnace scene: the lab's cube and camera, albedo 1, constant radiance 1."""
    scene = {
        "name": "furnace",
        "camera": {"origin": [3.0, 2.5, 4.0], "target": [0, 0, 0], "fov": 40},
        "render": {"spp": spp, "max_depth": 64},
        "objects": [{"mesh": "cube", "albedo": [1.0, 1.0, 1.0], "normal_map": normal_map}],
        "lights": [{"type": "constant", "radiance": [1.0, 1.0, 1.0]}],
        "mitsuba": {"use_shadowing_function": shadowing},
    }
    config = parse_config(yaml.safe_dump(scene), SCENES / "furnace.yaml")
    config.scene.camera.width = config.scene.camera.height = width
    return config


def tilt_texel(theta_deg: float = TILT_DEG) -> list[float]:
    t = np.radians(theta_deg)
    return encode_normals(np.array([np.sin(t), 0.0, np.cos(t)])).tolist()


@functools.cache
def furnace_integrator_class(variant: str):
    mi = load_mitsuba(variant)
    import drjit as dr

    class FurnaceIntegrator(mi.SamplingIntegrator):
        """Camera ray, one BSDF sample; radiance 1 where it leaves (dot(n_g, w) > 0)."""

        def __init__(self, props=None):
            super().__init__(props if props is not None else mi.Properties())

        def sample(self, scene, sampler, ray, medium=None, active=True):
            si = scene.ray_intersect(ray, active)
            hit = active & si.is_valid()
            bsdf = si.bsdf(ray)
            bs, weight = bsdf.sample(
                mi.BSDFContext(), si, sampler.next_1d(hit), sampler.next_2d(hit), hit
            )
            leaves = hit & (dr.dot(si.n, si.to_world(bs.wo)) > 0) & (bs.pdf > 0)
            value = dr.select(leaves, weight, 0.0)
            return dr.select(hit, value, 1.0), active, []

        def aov_names(self):
            return []

        def to_string(self):
            return "FurnaceIntegrator[]"

    return FurnaceIntegrator


@functools.cache
def light_sampling_integrator_class(variant: str):
    mi = load_mitsuba(variant)
    import drjit as dr

    class LightSamplingIntegrator(mi.SamplingIntegrator):
        """Camera ray, one environment sample, `bsdf.eval` there over the environment's pdf;
        radiance only where the direction leaves (dot(n_g, w) > 0). No BSDF sampling."""

        def __init__(self, props=None):
            super().__init__(props if props is not None else mi.Properties())

        def sample(self, scene, sampler, ray, medium=None, active=True):
            si = scene.ray_intersect(ray, active)
            hit = active & si.is_valid()
            env = scene.environment()
            ds, weight = env.sample_direction(si, sampler.next_2d(hit), hit)
            leaves = hit & (dr.dot(si.n, ds.d) > 0) & (ds.pdf > 0)
            value = si.bsdf(ray).eval(mi.BSDFContext(), si, si.to_local(ds.d), leaves)
            value = dr.select(leaves, value * weight, 0.0)
            return dr.select(hit, value, env.eval(si, ~hit)), active, []

        def aov_names(self):
            return []

        def to_string(self):
            return "LightSamplingIntegrator[]"

    return LightSamplingIntegrator


def cut_lobe_albedo(cos_theta: float, shadowing: bool = False, n: int = 600) -> float:
    """Albedo of a cosine lobe around n (angle theta to n_g) cut at the geometric surface,
    optionally times Mitsuba's shadowing term, by midpoint quadrature around n."""
    ct = float(np.clip(cos_theta, -1.0, 1.0))
    st = np.sqrt(max(0.0, 1.0 - ct * ct))
    u = (np.arange(n) + 0.5) / n
    a, b = np.meshgrid(u, u, indexing="ij")
    # Cosine-weighted directions around n = (st, 0, ct): r = sqrt(a), phi = 2 pi b.
    r, phi = np.sqrt(a), 2 * np.pi * b
    x, z = r * np.cos(phi), np.sqrt(1.0 - a)  # the lobe is symmetric in y
    # local frame of n: s = (ct, 0, -st), t = (0, 1, 0), n = (st, 0, ct)
    wz = x * -st + z * ct  # component along n_g
    value = (wz > 0).astype(float)
    if shadowing:
        tan2_theta = (1.0 - ct * ct) / max(ct * ct, 1e-12)
        alpha2 = min(0.125 * tan2_theta, 1.0)
        c = np.clip(wz, 1e-9, 1.0)  # Mitsuba measures w from the geometric normal
        tan2_w = (1.0 - c * c) / (c * c)
        value = value * 2.0 / (1.0 + np.sqrt(1.0 + alpha2 * tan2_w))
    return float(value.mean())


def expected_pixel(mode: str, shading_normal: np.ndarray, geo_normal: np.ndarray, shadowing):
    """Per-pixel expected furnace value of a mode (see the module docstring)."""
    if mode in ("flat", "microfacet"):
        return np.ones(shading_normal.shape[:-1])
    cos = np.clip(np.sum(shading_normal * geo_normal, -1), -1, 1)
    if mode == "mitsuba" and shadowing:
        keys = np.round(cos, 5)
        table = {k: cut_lobe_albedo(k, True) for k in np.unique(keys)}
        return np.vectorize(table.get)(keys)
    return (1.0 + cos) / 2.0


@dataclass
class FurnaceFigures:
    mode: str
    case: str
    mean: float
    se: float
    minimum: float
    maximum: float
    expected: float
    faces: dict = field(default_factory=dict)  # face label -> (mean, se, expected)

    def row(self) -> dict:
        return self.__dict__


def face_labels(geo_normal: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """'+x', '-y', ... per pixel from the geometric normal ('' off the object)."""
    axis = np.argmax(np.abs(geo_normal), -1)
    sign = np.take_along_axis(geo_normal, axis[..., None], -1)[..., 0] > 0
    names = np.array(["x", "y", "z"])[axis]
    labels = np.char.add(np.where(sign, "+", "-"), names)
    return np.where(valid, labels, "")


def interior(labels: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood lies on one face: a pixel's samples spread over its
    footprint, so edge pixels mix in the environment (1) or another face."""
    ndimage = import_held("scipy.ndimage")  # held: see `import_held`

    keep = np.zeros(labels.shape, bool)
    for face in set(labels.ravel()) - {""}:
        keep |= ndimage.binary_erosion(labels == face, np.ones((3, 3), bool))
    return keep


def run_furnace(
    mode: str,
    case: str = "tilt",
    seeds: int = 6,
    width: int = 64,
    spp: int = 16,
    shadowing: bool = False,
    integrator: str = "furnace",
) -> tuple[FurnaceFigures, np.ndarray]:
    """Render the furnace `seeds` times; figures with standard errors over the seeds.
    `integrator`: one of `INTEGRATORS` (module docstring)."""

    normal_map = tilt_texel() if case == "tilt" else CUBE_NORMAL
    config = furnace_config(normal_map, width, spp, shadowing)
    mi = load_mitsuba(config.scene.render.variant)
    objects = prepare_objects(config)
    with deferred_signals():  # a signal lands between passes (renderer.first_hit)
        if integrator in ("auto", "full"):
            plan = make_plan(config, objects, [mode], integrator, command="furnace")
            scene, _ = build_scene(mi, config, objects, mode, plan=plan)
        elif integrator == "mis":  # the plan's convex integrator without its closed form
            plan = make_plan(config, objects, [mode], "auto", command="furnace")
            mis = convex_integrator(mi, None, plan.polytope)
            scene, _ = build_scene(mi, config, objects, mode, integrator=mis, plan=plan)
        else:
            integ = {"furnace": furnace_integrator_class, "light": light_sampling_integrator_class}
            if integrator not in integ:
                raise ValueError(f"unknown furnace integrator {integrator!r}")
            scene, _ = build_scene(
                mi, config, objects, mode, integrator=integ[integrator](mi.variant())()
            )
    passes = []
    for s in range(seeds):
        with deferred_signals():
            passes.append(np.array(mi.render(scene, spp=spp, seed=s))[..., 0])
    images = np.stack(passes).astype(np.float64)
    hit, normals = mode_normals(config, objects, [mode])
    valid = hit.valid
    expected = expected_pixel(mode, normals[mode]["normal"], hit.geo_normal, shadowing)
    labels = face_labels(hit.geo_normal, valid)
    valid = interior(labels)
    per_seed = images[:, valid].mean(1)
    figures = FurnaceFigures(
        mode,
        case,
        float(per_seed.mean()),
        float(per_seed.std(ddof=1) / np.sqrt(seeds)),
        float(images.mean(0)[valid].min()),
        float(images.mean(0)[valid].max()),
        float(expected[valid].mean()),
    )
    for face in sorted(set(labels[valid])):
        here = (labels == face) & valid
        m = images[:, here].mean(1)
        figures.faces[face] = (
            float(m.mean()),
            float(m.std(ddof=1) / np.sqrt(seeds)),
            float(expected[here].mean()),
        )
    return figures, images.mean(0)


# ---------------------------------------------------------------- `nmcompare furnace`
INTEGRATORS = {
    "furnace": "",
    "light": " via light sampling",
    "auto": " via plan auto",
    "mis": " via MIS (convex integrator)",
    "full": " via plan full (path, MIS)",
}
"""How a row is estimated (module docstring) -> what its label adds."""
EXACT_EVERYWHERE = ("flat", "microfacet")
"""Modes whose expected value is exactly 1 on any map (albedo 1)."""


@dataclass(frozen=True)
class FurnaceRow:
    """One line of the furnace table: a normal map, a mode and how it is estimated."""

    case: str  # "tilt" (a constant 60-degree tilt) or "brick" (the lab's map)
    mode: str
    shadowing: bool = False  # Mitsuba's use_shadowing_function
    integrator: str = "furnace"  # a key of INTEGRATORS: BSDF sampling alone by default
    spp_factor: int = 1  # light sampling alone is noisier: more samples per pixel

    @property
    def label(self) -> str:
        extra = " + shadowing" if self.shadowing else ""
        return f"{self.mode}{extra}{INTEGRATORS[self.integrator]}"

    @property
    def checked(self) -> bool:
        """Rows whose derived value is exact: the constant tilt (the brick map varies within
        a pixel, where the expected value takes its centre), and on any map the modes whose
        value is 1 whatever the map."""
        return self.case == "tilt" or self.mode in EXACT_EVERYWHERE


LIGHT_SPP_FACTOR = 16
"""Light sampling alone: a white Lambertian's sample is 4 cos(theta) (variance 5/3, where
MIS's is under 0.1): 16x the samples bring its standard error near BSDF sampling's MIS rows."""

FURNACE_ROWS = [
    *(FurnaceRow("tilt", m) for m in ("flat", "no_tangent", "tbn", "mitsuba")),
    FurnaceRow("tilt", "mitsuba", shadowing=True),
    *(
        FurnaceRow(
            case, "microfacet", integrator=how, spp_factor=LIGHT_SPP_FACTOR if how == "light" else 1
        )
        for case in ("tilt", "brick")
        for how in INTEGRATORS
    ),
    *(FurnaceRow("brick", m) for m in ("no_tangent", "tbn", "mitsuba")),
    FurnaceRow("brick", "mitsuba", shadowing=True),
]
FURNACE_ALPHA = 1e-3
"""Chance per run that some checked row fails although its mode is right. A row fails when
|mean - expected| exceeds the Student-t quantile (seeds - 1 degrees of freedom, the
standard error is itself estimated from the seeds) at the Sidak-corrected level over the
checked rows, times the standard error (and 1e-6, for the rows that are exactly 1)."""
FURNACE_OUTPUTS = ["furnace.json", "furnace.png"]


@dataclass
class FurnaceReport:
    quick: bool
    settings: dict
    rows: list  # (FurnaceRow, FurnaceFigures, mean image)
    seconds: float

    @property
    def t(self) -> float:
        """How many standard errors a checked row may miss by (see `FURNACE_ALPHA`)."""
        stats = import_held("scipy.stats")  # held: see `import_held`

        checked = max(1, sum(row.checked for row, _, _ in self.rows))
        level = 1.0 - (1.0 - FURNACE_ALPHA) ** (1.0 / checked)
        return float(stats.t.ppf(1.0 - level / 2.0, self.settings["seeds"] - 1))

    def passes(self, row, fig) -> bool:
        return abs(fig.mean - fig.expected) <= max(self.t * fig.se, 1e-6)

    def failures(self) -> list[str]:
        return [
            f"furnace {row.case} {row.label}: mean {fig.mean:.4f} ± {fig.se:.4f} where "
            f"{fig.expected:.4f} is derived (more than {self.t:.2f} standard errors)"
            for row, fig, _ in self.rows
            if row.checked and not self.passes(row, fig)
        ]

    def to_json(self) -> dict:
        return {
            "schema": 1,
            "quick": self.quick,
            "settings": self.settings,
            "alpha": FURNACE_ALPHA,
            "t": self.t,
            "seconds": self.seconds,
            "ok": not self.failures(),
            "problems": self.failures(),
            "rows": [
                {
                    "case": row.case,
                    "mode": row.mode,
                    "label": row.label,
                    "shadowing": row.shadowing,
                    "integrator": row.integrator,
                    "checked": row.checked,
                    "spp": self.settings["spp"] * row.spp_factor,
                    "mean": fig.mean,
                    "se": fig.se,
                    "expected": fig.expected,
                    "min": fig.minimum,
                    "max": fig.maximum,
                    "faces": {
                        face: {"mean": m, "se": s, "expected": e}
                        for face, (m, s, e) in fig.faces.items()
                    },
                }
                for row, fig, _ in self.rows
            ],
        }


def select_rows(modes: list[str] | None) -> list[FurnaceRow]:
    return [row for row in FURNACE_ROWS if modes is None or row.mode in modes]


def run_suite(quick: bool, modes: list[str] | None = None, on_row=None) -> FurnaceReport:
    """Every row of `FURNACE_ROWS` (for `modes`): 64 px, 8 spp x 16 seeds; quick: 32 px,
    4 spp x 16 seeds (the standard errors say what that costs). Seeds are what the
    standard error is estimated from, so there are many, each cheap."""
    import time

    settings = (
        {"width": 32, "spp": 4, "seeds": 16} if quick else {"width": 64, "spp": 8, "seeds": 16}
    )
    start = time.perf_counter()
    rows = []
    for row in select_rows(modes):
        spp = settings["spp"] * row.spp_factor
        fig, image = run_furnace(
            row.mode, row.case, settings["seeds"], settings["width"], spp, row.shadowing,
            row.integrator,
        )  # fmt: skip
        rows.append((row, fig, image.astype(np.float32)))
        if on_row is not None:
            on_row(row)
    return FurnaceReport(quick, settings, rows, time.perf_counter() - start)


def furnace_sheet(report: FurnaceReport, path) -> None:
    """The mean image of every row on one colour scale (1 = energy kept), titled with its
    figures: where a mode loses energy is where its face darkens."""
    matplotlib = import_held("matplotlib")  # held: a half-made import breaks later ones
    matplotlib.use("Agg")
    plt = import_held("matplotlib.pyplot")

    n = len(report.rows)
    cols = min(n, 6)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols, 2.6 * rows + 0.6), squeeze=False)
    shown = None
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (row, figs, image) in zip(axes.ravel(), report.rows, strict=False):
        shown = ax.imshow(image, cmap="magma", vmin=0.0, vmax=1.0, interpolation="nearest")
        expected = f"{figs.expected:.3f}"
        ax.set_title(
            f"{row.case}: {row.label}\n{figs.mean:.3f} ± {figs.se:.3f}, exp. {expected}",
            fontsize=7,
        )
    if shown is not None:
        fig.colorbar(shown, ax=axes.ravel().tolist(), shrink=0.6, label="radiance (1 = kept)")
    fig.suptitle(
        f"white furnace: albedo 1 in radiance 1, {report.settings['width']} px, "
        f"{report.settings['spp']} spp x {report.settings['seeds']} seeds",
        fontsize=9,
    )
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


def write_outputs(report: FurnaceReport, outs) -> list:
    """furnace.json and furnace.png through an `OutputSet`, committed together."""
    import json
    from pathlib import Path

    text = json.dumps(report.to_json(), indent=2, allow_nan=False)
    outs.stage("furnace.json", lambda temp: Path(temp).write_text(text + "\n"))
    outs.stage("furnace.png", lambda temp: furnace_sheet(report, temp))
    return outs.commit()


def furnace(quick: bool = False, modes: list[str] | None = None) -> FurnaceReport:
    """The white furnace: an albedo-1 cube in a constant environment of radiance 1.

    Parameters
    ----------
    quick : bool
        32x32 at 4 spp x 16 seeds instead of 64x64 at 8 spp x 16 seeds.
    modes : list of str, optional
        Modes to run (default: every mode the furnace has rows for).

    Returns
    -------
    FurnaceReport
        Per row the mean radiance, its standard error and the value derived for it;
        `failures()` lists the checked rows outside their bound.
    """
    return run_suite(quick, modes)
