"""`nmcompare stress`: a built-in suite of hard cases, rendered in every mode, checked.

Normal mapping is where path tracers produce NaNs, black fringes and energy from nowhere.
Each case here is a `SceneConfig` built from generated YAML (textures from `nmcompare/data/textures`
by absolute path, or tiny 8-bit maps written to a temporary folder), rendered in every
mode through `nmcompare.rendering.renderer.render`, and measured (`measure`, on plain arrays):

- **nan / inf / negative**: pixels with a NaN, an Inf or a negative channel. Must be 0.
- **fringe**: the share of *directly lit* pixels that are black. A pixel is directly lit
  when the ray through its centre hits an object whose geometric normal n_g faces at
  least one delta light: dot(n_g, -d) > 0 for a directional light travelling along d,
  dot(n_g, x_light - x) > 0 for a point light (both as cosines above 1e-6, so that a
  light in the plane of a face does not light it by rounding), and the light is not zero.
  It is black when every channel is exactly 0 over all its samples. Cast shadows count too (on a
  non-convex scene `flat` shows that baseline); above it, black lit pixels are normal
  mapping's fringes (a mapped normal facing away from the light, a cut lobe).
- **max / bound**: the largest value against a per-sample analytic bound (`bound`) that
  no correct mode may exceed, derived for a Lambertian (Mitsuba `diffuse`) nested BSDF of
  largest albedo a under delta lights and a constant environment L:

      flat:          a/pi * sum_l E_l      + 2 a L
      normal mapped: a/pi * sum_l E_perp_l + 2 a L   (tbn, no_tangent, mitsuba, microfacet)

  E_l is the largest irradiance a light gives any surface point (a point light of
  intensity I: I h / r^3 at the triangle's point nearest the light, h its height over the
  plane; a directional light: its irradiance times the largest cos over faces), E_perp_l
  the same without the cosine (I / r^2; the irradiance itself), because a mapped normal can
  face the light where n_g does not: that is normal mapping's gain, up to 1/cos(n_g, l),
  and a diffuse lobe's cos(n_p, l) <= 1. Light under the geometric surface reaches nothing
  (the below-surface policy, and shadow rays). The environment term is 2 a L, not a L,
  because MIS adds one BSDF and one light sample per path, each weighted to at most a L.
  On a scene the plan does not find convex (Mitsuba's `path`), interreflection adds at
  most a times the largest radiance again: the bound is divided by (1 - a) (no bound for
  a = 1). `microfacet` gets twice the delta-light term: its tangent facet is a mirror, so
  the perturbed facet sees each light once directly and once mirrored (its `eval` stops
  at two events); and its MIS light samples divide by an approximate pdf, so its
  environment term is bounded in the mean, not per sample: a max above the bound there is
  noise of the estimator, not energy from nowhere (max/bound is reported, not asserted).
- **seconds**: the mode's render time (kernel compilation included; 0 for a mode the plan
  renders once as an identical earlier one).

A light of 1e30 (the largest `config.MAX_COLOR` takes) must render finite; 1e31 is refused
when the scene is read (the case records the sentence). The long accumulation (1024x1024
at 4096 spp, not in `--quick`) must be finite and equal in mean to two shorter runs with
other seeds within 4 standard errors (`compare_means`).
"""

from __future__ import annotations

import json
import math
import re
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from nmcompare.core.errors import UserError
from nmcompare.data import SCENES, TEXTURES
from nmcompare.io.preview import BACKGROUND, GAP, LABEL_HEIGHT, _font, tonemap
from nmcompare.modes import NAMES, REGISTRY, parse_list
from nmcompare.rendering.renderer import render
from nmcompare.scene.config import SceneConfig, load_config, parse_config
from nmcompare.scene.prepare import prepare_objects

BRICK = str(TEXTURES / "cube_normal.png")
ALBEDO = str(TEXTURES / "cube_diffuse.png")
HARD_SCENES = SCENES / "hard"
GRAZING_QUICK = (80.0, 85.0, 89.0, 89.9)
GRAZING_FULL = (80.0, 82.5, 85.0, 87.5, 89.0, 89.5, 89.9)
QUICK = {"size": 32, "spp": 4}
FULL = {"size": 128, "spp": 32}
LONG = {"size": 1024, "spp": 4096, "spp_ratio": 64}
MEAN_Z = 4.0
MIN_COS = 1e-6  # a light in the surface's plane (to float32 rounding) lights nothing
SCHEMA_VERSION = 1


@dataclass
class Case:
    """One hard case: a scene to render, or a scene text the reader must refuse."""

    name: str
    description: str
    config: SceneConfig | None = None
    refusal: str | None = None  # the reader's sentence, for a case meant to be refused
    long: bool = False


@dataclass
class Figures:
    """What `measure` finds in one mode's image of one case."""

    mode: str
    nan: int
    inf: int
    negative: int
    lit_pixels: int
    fringe: float | None  # share of lit pixels that are black; None with no lit pixel
    max: float  # over finite values
    bound: float | None
    max_over_bound: float | None
    seconds: float = 0.0
    same_as: str | None = None

    @property
    def bad(self) -> bool:
        return bool(self.nan or self.inf or self.negative)


# --- measuring (plain arrays, so tests can feed it anything) -------------------------------


def measure(mode: str, radiance: np.ndarray, lit: np.ndarray, bound: float | None) -> Figures:
    """Counts, fringe share and max/bound of one (H, W, 3) image; `lit`: (H, W) bool."""
    nan = np.isnan(radiance).any(-1)
    inf = np.isinf(radiance).any(-1)
    negative = (radiance < 0).any(-1)  # NaN compares False
    finite = np.isfinite(radiance)
    top = float(radiance[finite].max()) if finite.any() else 0.0
    black = (radiance == 0).all(-1)
    n_lit = int(lit.sum())
    fringe = float((black & lit).sum() / n_lit) if n_lit else None
    ratio = top / bound if bound is not None and bound > 0 and math.isfinite(bound) else None
    return Figures(
        mode, int(nan.sum()), int(inf.sum()), int(negative.sum()), n_lit, fringe, top, bound, ratio
    )


def lit_mask(config: SceneConfig, hit) -> np.ndarray:
    """Pixels whose first hit's geometric normal faces a non-zero delta light (one light
    at a time: memory grows with the pixels, not pixels x lights)."""
    n = hit.geo_normal.astype(np.float64)
    lit = np.zeros(hit.valid.shape, bool)
    for light in config.scene.lights:
        if light.type == "directional" and max(light.irradiance) > 0:
            d = -np.asarray(light.direction, np.float64)
            lit |= n @ (d / np.linalg.norm(d)) > MIN_COS
        elif light.type == "point" and max(light.intensity) > 0:
            to_light = np.asarray(light.position, np.float64) - hit.position
            distance = np.linalg.norm(to_light, axis=-1)
            lit |= np.einsum("hwc,hwc->hw", n, to_light) > MIN_COS * distance
    return lit & hit.valid


def light_irradiance(config: SceneConfig, objects) -> tuple[float, float, float]:
    """(sum of the lights' largest irradiance with the cosine, without it, environment L)
    over every triangle of every object (see the module docstring)."""
    import trimesh.triangles

    tris = np.concatenate([o.mesh.corner_positions for o in objects]).astype(np.float64)
    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(normal, axis=1)
    tris, normal = tris[length > 0], normal[length > 0] / length[length > 0, None]
    e_geo = e_perp = env = 0.0
    for light in config.scene.lights:
        if light.type == "constant":
            env += max(light.radiance)
        elif light.type == "directional":
            d = -np.asarray(light.direction, np.float64)
            cos = float((normal @ (d / np.linalg.norm(d))).max())
            e_geo += max(light.irradiance) * max(cos, 0.0)
            e_perp += max(light.irradiance) if cos > 0 else 0.0
        else:
            x = np.asarray(light.position, np.float64)
            near = trimesh.triangles.closest_point(tris, np.broadcast_to(x, (len(tris), 3)))
            r = np.linalg.norm(x - near, axis=1)
            h = np.einsum("ij,ij->i", x - tris[:, 0], normal)
            up = h > 0
            if up.any():
                with np.errstate(divide="ignore"):
                    e_geo += max(light.intensity) * float((h[up] / r[up] ** 3).max())
                    e_perp += max(light.intensity) * float((1.0 / r[up] ** 2).max())
    return e_geo, e_perp, env


def bound(mode: str, config: SceneConfig, objects, convex: bool) -> float | None:
    """The per-sample bound on any pixel's value in `mode` (module docstring), or None."""
    albedo = max(float(o.albedo.max()) for o in objects)
    e_geo, e_perp, env = light_irradiance(config, objects)
    mapped = REGISTRY[mode].uses_normal_map and any(o.normal_map is not None for o in objects)
    delta = e_perp if mapped else e_geo
    if mode == "microfacet" and mapped:
        delta *= 2.0
    value = albedo / math.pi * delta + 2.0 * albedo * env
    if not convex:
        if albedo >= 1.0:
            return None
        value /= 1.0 - albedo
    return value if math.isfinite(value) else None


def compare_means(long: np.ndarray, short_a: np.ndarray, short_b: np.ndarray, ratio: float):
    """Mean of a long run against two short runs with other seeds: (long mean, short mean,
    z). The short runs' pixel-wise difference gives the per-pixel variance at the short
    spp, which `ratio` (long spp / short spp) scales to the long run's."""
    n = long.size
    var = float(np.var((short_a.astype(np.float64) - short_b) / math.sqrt(2.0)))
    se_short = math.sqrt(var / n / 2.0)  # mean of the two short runs
    se_long = math.sqrt(var / n / ratio)
    short = (float(short_a.mean()) + float(short_b.mean())) / 2.0
    mean = float(long.mean())
    se = math.hypot(se_short, se_long)
    z = (mean - short) / se if se > 0 else (0.0 if mean == short else math.inf)
    return mean, short, z


# --- the cases ------------------------------------------------------------------------------


def _scene(name: str, size: int, spp: int, **parts) -> dict:
    scene = {
        "name": re.sub(r"[^A-Za-z0-9_.-]", "_", name),
        "camera": {"origin": [3.0, 2.5, 4.0], "target": [0.0, 0.0, 0.0], "fov": 40},
        "render": {"spp": spp},
        "objects": [{"mesh": "cube", "albedo": [0.8, 0.8, 0.8], "normal_map": BRICK}],
        "lights": [
            {"type": "point", "position": [2.0, 3.0, 2.0], "intensity": [30.0, 30.0, 30.0]},
            {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
        ],
    }
    scene.update(parts)
    scene["camera"] = {**scene["camera"], "width": size, "height": size}
    return scene


def _parse(scene: dict, folder: Path) -> SceneConfig:
    return parse_config(yaml.safe_dump(scene, sort_keys=False), folder / f"{scene['name']}.yaml")


def _png(folder: Path, name: str, texels: np.ndarray) -> str:
    from PIL import Image

    path = folder / name
    Image.fromarray(texels.astype(np.uint8), "RGB").save(path)
    return str(path)


def grazing(theta: float, size: int, spp: int, folder: Path) -> Case:
    """View and light theta from the top face's normal (view in the x-y plane, light in
    the y-z plane), fov narrowed so the foreshortened face fills part of the image."""
    t = math.radians(theta)
    target = [0.0, 1.0, 0.0]
    origin = [4.0 * math.sin(t), 1.0 + 4.0 * math.cos(t), 0.0]
    fov = max(0.05, math.degrees(3.0 * math.cos(t) / 4.0))
    light = [0.0, -math.cos(t), -math.sin(t)]
    scene = _scene(
        f"grazing_{theta:g}",
        size,
        spp,
        camera={"origin": origin, "target": target, "up": [0.0, 0.0, 1.0], "fov": fov},
        lights=[{"type": "directional", "direction": light, "irradiance": [3.0, 3.0, 3.0]}],
    )
    return Case(f"grazing {theta:g}°", f"view and light {theta:g}° from n", _parse(scene, folder))


def build_cases(quick: bool, folder: Path) -> list[Case]:
    """The suite; generated textures are written into `folder`."""
    size, spp = (QUICK if quick else FULL).values()
    cases = [grazing(t, size, spp, folder) for t in (GRAZING_QUICK if quick else GRAZING_FULL)]

    def add(name, description, **parts):
        cases.append(Case(name, description, _parse(_scene(name, size, spp, **parts), folder)))

    cube = {"mesh": "cube", "albedo": [0.8, 0.8, 0.8]}
    add(
        "slope x50",
        "brick map, normal_scale 50",
        objects=[{**cube, "normal_map": BRICK, "normal_scale": 50.0}],
    )
    rng = np.random.default_rng(0)
    phi = rng.uniform(0, 2 * np.pi, (16, 16))
    z = rng.choice([128, 129], (16, 16))  # decodes to z = 0.0039 or 0.0118: at the horizon
    horizon = np.stack([127.5 + 127 * np.cos(phi), 127.5 + 127 * np.sin(phi), z], -1)
    add(
        "horizon texels",
        "texels 89.3-89.8° from n",
        objects=[{**cube, "normal_map": _png(folder, "horizon.png", np.round(horizon))}],
    )
    away = np.radians(88.0)
    texel = [0.5 - 0.5 * math.sin(away), 0.5, 0.5 + 0.5 * math.cos(away)]
    add(
        "away from viewer",
        "tilt 88° toward -u, camera grazing +x face",
        objects=[{**cube, "normal_map": texel}],
        camera={"origin": [6.0, 0.6, 0.3], "target": [0.0, 0.0, 0.0], "fov": 40},
    )
    flat8 = np.full((8, 8, 3), (128, 128, 255))
    add(
        "8-bit 128",
        "8-bit map of 128,128,255 (0.3° tilt)",
        objects=[{**cube, "normal_map": _png(folder, "flat128.png", flat8)}],
    )
    below = np.full((16, 16, 3), (128, 128, 255))
    below[2::5, 3::5] = (128, 128, 0)  # straight down
    below[4::5, 1::5] = (255, 128, 40)  # 41° below the surface
    add(
        "texels below",
        "isolated texels pointing below the surface",
        objects=[{**cube, "normal_map": _png(folder, "below.png", below)}],
    )
    for path in sorted(HARD_SCENES.glob("*.yaml")):
        config = load_config(path)
        config.scene.camera.width = config.scene.camera.height = size
        config.scene.render.spp = spp
        cases.append(Case(f"hard/{path.stem}", "nmcompare/data/scenes/hard", config))
    add(
        "camera 1e-4",
        "camera 2e-4 from the +z face (1e-4 of the size)",
        camera={"origin": [0.3, 0.2, 1.0002], "target": [0.3, 0.2, 1.0], "fov": 40},
    )
    add(
        "light on surface",
        "point lights on and 1e-4 above the top face",
        lights=[
            {"type": "point", "position": [0.3, 1.0, 0.2], "intensity": [10.0, 10.0, 10.0]},
            {"type": "point", "position": [-0.4, 1.0001, 0.5], "intensity": [1e-8, 1e-8, 1e-8]},
        ],
    )
    big = [1e30] * 3
    add(
        "light 1e30",
        "point, directional and environment at 1e30",
        lights=[
            {"type": "point", "position": [2.0, 3.0, 2.0], "intensity": big},
            {"type": "directional", "direction": [-1.0, -1.0, -0.5], "irradiance": big},
            {"type": "constant", "radiance": big},
        ],
    )
    refused = _scene(
        "light_1e31",
        size,
        spp,
        lights=[{"type": "point", "position": [2.0, 3.0, 2.0], "intensity": [1e31] * 3}],
    )
    try:
        case = Case("light 1e31", "point light of 1e31: refused", _parse(refused, folder))
    except UserError as err:
        case = Case("light 1e31", "point light of 1e31: refused", refusal=str(err))
    cases.append(case)
    if not quick:
        scene = _scene("long", LONG["size"], LONG["spp"])
        scene["lights"].append({"type": "constant", "radiance": [0.05, 0.05, 0.05]})
        cases.append(
            Case("long 4096 spp", "1024x1024 at 4096 spp", _parse(scene, folder), long=True)
        )
    return cases


def select_modes(text: str | None, quick: bool) -> list[str]:
    """--modes as a list (every mode by default; --quick leaves out geometry modes)."""
    if text is None:
        return [m for m in NAMES if not (quick and REGISTRY[m].changes_geometry)]

    return parse_list(text)


# --- running ------------------------------------------------------------------------------


@dataclass
class CaseResult:
    name: str
    description: str
    refusal: str | None = None
    plan: str | None = None
    figures: list[Figures] = field(default_factory=list)
    thumbnails: dict = field(default_factory=dict)  # mode -> (H, W, 3) float32 radiance
    long: dict | None = None
    problems: list[str] = field(default_factory=list)


def render_case(case: Case, modes: list[str]):
    """The render (a function of its own, so tests can inject values)."""

    return render(case.config, modes, case.config.scene.render.spp)


def run_case(case: Case, modes: list[str]) -> CaseResult:
    result = CaseResult(case.name, case.description, refusal=case.refusal)
    if case.config is None:
        return result
    if case.name == "light 1e31":
        result.problems.append("a light of 1e31 was not refused when the scene was read")
    objects = prepare_objects(case.config)
    rendered = render_case(case, modes)
    result.plan = str(rendered.plan)
    convex = rendered.plan.integrator == "convex"
    lit = lit_mask(case.config, rendered.first_hit)
    for mode, image in rendered.modes.items():
        figures = measure(mode, image.radiance, lit, bound(mode, case.config, objects, convex))
        figures.seconds, figures.same_as = image.seconds, image.same_as
        result.figures.append(figures)
        result.thumbnails[mode] = image.radiance
        for what in ("nan", "inf", "negative"):
            if getattr(figures, what):
                result.problems.append(f"{case.name}/{mode}: {getattr(figures, what)} {what} px")
    if case.long:
        result.long = long_check(case, modes, rendered)
        result.problems += result.long.pop("problems")
    return result


def long_check(case: Case, modes: list[str], rendered) -> dict:
    """The long run's mean per mode against two short runs (1/64 of its spp) with other
    seeds, which also give the per-pixel variance (`compare_means`)."""

    config = case.config
    seed, spp = config.scene.render.seed, config.scene.render.spp
    short_spp = max(1, spp // LONG["spp_ratio"])
    short = {}
    for k in (1, 2):
        config.scene.render.seed = seed + k
        short[k] = render(config, modes, short_spp)
    config.scene.render.seed = seed
    out, problems = {}, []
    for mode, image in rendered.modes.items():
        a, b = short[1].modes[mode].radiance, short[2].modes[mode].radiance
        mean, short_mean, z = compare_means(image.radiance, a, b, spp / short_spp)
        out[mode] = {"mean": mean, "short_mean": short_mean, "short_spp": short_spp, "z": z}
        if not abs(z) <= MEAN_Z:
            problems.append(f"{case.name}/{mode}: mean {mean:.6g} vs {short_mean:.6g} (z {z:.1f})")
    return {**out, "problems": problems}


@dataclass
class StressReport:
    quick: bool
    modes: list[str]
    cases: list[CaseResult]
    seconds: float

    @property
    def problems(self) -> list[str]:
        return [p for c in self.cases for p in c.problems]

    @property
    def exit_code(self) -> int:
        return 1 if self.problems else 0

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA_VERSION,
            "quick": self.quick,
            "modes": self.modes,
            "seconds": self.seconds,
            "ok": not self.problems,
            "problems": self.problems,
            "cases": [
                {
                    "name": c.name,
                    "description": c.description,
                    "refused": c.refusal,
                    "plan": c.plan,
                    "results": [asdict(f) for f in c.figures],
                    **({"long": c.long} if c.long is not None else {}),
                }
                for c in self.cases
            ],
        }


def run_stress(
    quick: bool, modes: list[str], on_case=None, folder: Path | None = None
) -> StressReport:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nmcompare-stress-") as temp:
        cases = build_cases(quick, Path(folder or temp))
        results = []
        for case in cases:
            results.append(run_case(case, modes))
            if on_case:
                on_case(results[-1])
    return StressReport(quick, modes, results, time.perf_counter() - start)


# --- outputs --------------------------------------------------------------------------------

TILE = 64
LABEL_WIDTH = 190


def sheet_size(rows: int, cols: int) -> tuple[int, int]:
    return LABEL_WIDTH + cols * (TILE + GAP) + GAP, LABEL_HEIGHT + rows * (TILE + GAP) + GAP


def contact_sheet(report: StressReport):
    """One labelled row per case, one column per mode; each row exposed to its own 99th
    percentile (mapped to 0.5; values span 1e-10 to 1e30 across cases), NaN/Inf painted magenta."""
    from PIL import Image, ImageDraw

    width, height = sheet_size(len(report.cases), len(report.modes))
    canvas = Image.new("RGB", (width, height), BACKGROUND)
    draw = ImageDraw.Draw(canvas)
    font = _font(12)
    for c, mode in enumerate(report.modes):
        x = LABEL_WIDTH + GAP + c * (TILE + GAP) + TILE / 2
        draw.text((x, LABEL_HEIGHT / 2), mode, fill=(235, 235, 235), font=font, anchor="mm")
    for r, case in enumerate(report.cases):
        y = LABEL_HEIGHT + r * (TILE + GAP)
        draw.text((GAP, y + TILE / 2), case.name, fill=(200, 200, 200), font=font, anchor="lm")
        values = [v[np.isfinite(v)] for v in case.thumbnails.values()]
        values = np.concatenate(values) if values else np.zeros(1)
        scale = float(np.percentile(values, 99)) if values.size else 1.0
        for c, mode in enumerate(report.modes):
            x = LABEL_WIDTH + GAP + c * (TILE + GAP)
            image = case.thumbnails.get(mode)
            if image is None:
                draw.text(
                    (x + TILE / 2, y + TILE / 2),
                    "refused" if case.refusal else "-",
                    fill=(160, 160, 160),
                    font=font,
                    anchor="mm",
                )
                continue
            bad = ~np.isfinite(image).all(-1)
            tile = tonemap(np.clip(0.5 * image / (scale if scale > 0 else 1.0), 0, None))
            tile[bad] = (255, 0, 255)
            thumb = Image.fromarray(tile).resize((TILE, TILE), Image.NEAREST)
            canvas.paste(thumb, (int(x), y))
    return canvas


def write_outputs(report: StressReport, outs) -> list[Path]:
    """stress.json and stress.png through an `OutputSet`, committed together."""
    text = json.dumps(report.to_json(), indent=2, allow_nan=False, default=_json_default)
    outs.stage("stress.json", lambda temp: Path(temp).write_text(text + "\n"))
    outs.stage("stress.png", lambda temp: contact_sheet(report).save(temp, "PNG"))
    return outs.commit()


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value))


OUTPUT_FILES = ["stress.json", "stress.png"]


def stress(quick: bool = False, modes: list[str] | None = None) -> StressReport:
    """Render the built-in hard cases in every mode and count what is not finite.

    Parameters
    ----------
    quick : bool
        32x32 at 4 spp, and no geometry modes unless `modes` names them.
    modes : list of str, optional
        Modes to render (default: every mode).

    Returns
    -------
    StressReport
        Per case and mode the NaN, Inf and negative pixel counts and the largest value;
        `exit_code` is 1 where any is not finite or is negative.
    """
    chosen = select_modes(None, quick) if modes is None else parse_list(",".join(modes))
    return run_stress(quick, chosen)
