"""The effect plan: simulate only the light transport that can show in the image.

`make_plan` looks at a prepared scene and decides, with a reason for each decision:

- **visibility**: one convex object is unoccluded in direction w exactly when
  dot(n_g, w) > 0, so no shadow ray and no secondary ray is needed (`convex_integrator`);
  anything else gets Mitsuba's `path`, and so, per mode, does a mode that renders other
  geometry (`displaced`: its relief is concave);
- **first hit**: on a closed convex mesh of few triangles the camera ray's hit is found
  from the face planes (`first_hit`), not by Embree;
- **depth**: direct light only where nothing can be reflected onto the object, else
  `render.max_depth` (auto: `scene.GENERAL_DEPTH`) with Mitsuba's Russian roulette;
- **lights**: delta lights evaluated at every sample (convex case); a light with zero
  power, or one that shines only on faces the camera cannot see, is dropped; Mitsuba's
  `path` chooses among the emitters in proportion to their irradiance
  (`sampling_weights`), not uniformly;
- **environment / shading** (convex case, per mode): a Lambertian BSDF in a shading frame
  (flat, no_tangent, tbn; Mitsuba's normalmap on a mesh whose vertex normals are its face
  normals) gets the environment in closed form, zero variance, and its delta lights by
  formula (`convex_integrator`, `CLOSED_FORM`); any other BSDF (a `principled` material's
  glossy lobe included) gets the environment by MIS of the BSDF and the environment and
  its delta lights through `bsdf.eval`;
- **emission**: an object's emission (`modes.material`) is added at the camera ray's hit
  (convex case: a lone convex object cannot light itself); Mitsuba's `path` sees it at
  every hit and samples it as a light;
- **modes**: a mode that cannot differ from an earlier one (no normal map) is rendered once;
- **outputs**: first-hit normals only when the command needs them;
- **sampler**: `ldsampler` where the convex integrator runs and spp is a power of two
  (`sampler_decision`: what was measured), else `independent`.

The `full` plan is the comparison point: Mitsuba's `path` at depth `FULL_DEPTH`, the
`independent` sampler, every light, every mode rendered.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nmcompare import modes as modes_registry
from nmcompare.core.budget import plan_passes
from nmcompare.modes.material import is_lambertian
from nmcompare.rendering import polytope as first_hit
from nmcompare.rendering.convex_integrator import convex_integrator
from nmcompare.scene.config import SceneConfig

PLANS = ("auto", "full")
FULL_DEPTH = 8
LOW_DISCREPANCY = "ldsampler"
MEASURED = (
    "benchmarks/bench_plan.py --samplers, cube.yaml 256x256 at 64 spp: RMSE 3.7-8.8x lower "
    "than independent (tbn 0.00162 -> 0.00020) for 0-15% more seconds per sample "
    "(quiet and loaded runs)"
)


FIRST_HIT_MEASURED = (
    f"faster than Embree up to {first_hit.TEST_LIMIT} plane and triangle tests per ray "
    "(benchmarks/bench_plan.py --first-hit)"
)


def _power_of_4(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0 and (n.bit_length() - 1) % 2 == 0


def sampler_decision(analytic: bool, spp: int, pixels: int, command: str) -> tuple[str, str]:
    """(sampler, reason): with visibility and the environment in closed form the integrand
    left is the pixel footprint (texture and edges), where a scrambled low-discrepancy
    sampler lowers the error at equal spp (a different seed is a different scramble, so
    seeds stay independent). Mitsuba 3.9's `ldsampler` rounds a sample count up to a
    power of 4 of at least 4 (1 spp renders 4), so it is taken only where every render
    pass (`budget.plan_passes`) has one, and the spp recorded is the spp rendered;
    `nmcompare bench` keeps `independent`, whose error its model (RMSE ~ 1 / sqrt(spp), the
    reference sized from the 1-spp variance) describes."""

    if not analytic:
        return "independent", "Mitsuba's path: bounces of many dimensions"
    if command == "bench":
        return "independent", "bench's error model assumes independent samples"
    passes = plan_passes(pixels, spp)
    if passes.extra or not _power_of_4(passes.base) or passes.base < 4:
        return "independent", f"{spp} spp is not a power of 4 of 4 or more per pass (ldsampler "
        "would round it up)"
    return LOW_DISCREPANCY, f"the pixel footprint is all that is left; {MEASURED}"


@dataclass(frozen=True)
class Decision:
    topic: str  # visibility, depth, lights, modes, outputs, sampler
    choice: str
    reason: str

    def line(self) -> str:
        return f"{self.topic}: {self.choice} ({self.reason})"


@dataclass
class Plan:
    name: str  # "auto" or "full"
    integrator: str  # "convex" (analytic visibility) or "path" (Mitsuba's)
    max_depth: int
    sampler: str
    lights: tuple[int, ...]  # indices into config.scene.lights that are rendered
    dropped: dict[int, str] = field(default_factory=dict)  # light index -> reason
    same_as: dict[str, str] = field(default_factory=dict)  # mode -> earlier identical mode
    outputs: tuple[str, ...] = ("radiance",)
    decisions: tuple[Decision, ...] = ()
    mode_depths: dict[str, int] = field(default_factory=dict)
    """Modes that render other geometry (the relief): Mitsuba's `path` at this depth, while
    the other modes keep `integrator` (the visibility decision is per mode)."""
    closed_form: dict[str, str] = field(default_factory=dict)
    """Convex integrator: mode -> its closed form (`convex_integrator.CLOSED_FORMS`); a mode
    not listed gets the environment by MIS."""
    polytope: first_hit.Polytope | None = None
    """Convex integrator: the lone object's planes for the analytic first hit, else Embree."""
    weights: dict = field(default_factory=dict)
    """Mitsuba's path: emitter-sampling weights (`sampling_weights`), by light index and,
    for an object's emission, by "object_<index>"; empty: Mitsuba's uniform choice."""

    def integrator_dict(self, mi, mode: str | None = None):
        if mode in self.mode_depths:
            return {"type": "path", "max_depth": self.mode_depths[mode]}
        if self.integrator == "convex":
            return convex_integrator(mi, self.closed_form.get(mode), self.polytope)
        return {"type": "path", "max_depth": self.max_depth}

    def sampler_dict(self, spp: int) -> dict:
        return {"type": self.sampler, "sample_count": spp}

    def lines(self) -> list[str]:
        return [f"plan: {self.name}"] + [d.line() for d in self.decisions]

    def __str__(self) -> str:
        """One line for the EXR header."""
        same = ",".join(f"{m}={o}" for m, o in self.same_as.items()) or "none"
        return (
            f"{self.name}: integrator {self.integrator}, max_depth {self.max_depth}, "
            f"sampler {self.sampler}, lights {','.join(map(str, self.lights)) or 'none'}, "
            f"dropped {','.join(map(str, self.dropped)) or 'none'}, same {same}, "
            f"outputs {','.join(self.outputs)}, "
            f"first hit {'analytic' if self.polytope is not None else 'embree'}"
            + "".join(f", {m}: path max_depth {d}" for m, d in self.mode_depths.items())
            + "".join(f", {m}: {c}" for m, c in self.closed_form.items())
        )


GLOSSY = "a principled material is glossy, and the closed forms are for a Lambertian BSDF"
LAMBERT_MODES = ("flat", "no_tangent", "tbn", "microfacet")
"""Modes whose BSDF is Lambertian about their shading normal on a diffuse material:
`microfacet` too, whose walk on a Lambertian facet sums to a Lambertian about the surface
with albedo rho_eff (`modes.microfacet`, `eval_diffuse_reflectance`)."""
"""Modes whose BSDF is Mitsuba's `diffuse` evaluated with one shading normal, limited to
the visible hemisphere H(n_g) (`shaders` policy 2 for the perturbed ones)."""


def _flat_normals(mesh) -> bool:
    """Every vertex normal equals its face's normal (to 1e-6): Mitsuba's local frame at a
    hit (the interpolated normal) is then the geometric one."""
    p = mesh.corner_positions
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1)
    keep = length > 0
    face = n[keep] / length[keep, None]
    corners = mesh.normals[mesh.faces[keep]]
    return bool(np.all(np.einsum("fi,fki->fk", face, corners) > 1.0 - 1e-6))


def closed_forms(config: SceneConfig, obj, mode_list) -> tuple[dict[str, str], dict[str, str]]:
    """(mode -> closed form, mode -> why not) for a lone convex object (see the module)."""
    forms, why_not = {}, {}
    options = config.scene.mitsuba
    for mode in mode_list:
        entry = modes_registry.get(mode)
        if entry.changes_geometry:
            continue
        if not is_lambertian(obj):
            why_not[mode] = GLOSSY
        elif mode in LAMBERT_MODES or (entry.uses_normal_map and obj.normal_map is None):
            forms[mode] = "lambert"  # without a map a normal-map mode is `flat`
        elif mode == "mitsuba" and not _flat_normals(obj.mesh):
            why_not[mode] = "Mitsuba's normalmap bounds it by the interpolated normal"
        elif mode == "mitsuba":
            forms[mode] = "normalmap_shadowed" if options.use_shadowing_function else "normalmap"
        else:
            why_not[mode] = "not a Lambertian BSDF"
    return forms, why_not


def _environment_decision(forms, why_not, has_env: bool) -> Decision:
    if not has_env:
        text = ", ".join(forms) or "none"
        return Decision(
            "environment",
            "none",
            f"delta lights by formula (a / pi max(0, n_s . w)) for {text}"
            + "".join(f"; {m} through bsdf.eval ({r})" for m, r in why_not.items()),
        )
    parts = []
    lambert = [m for m, f in forms.items() if f == "lambert"]
    if lambert:
        parts.append(f"{', '.join(lambert)}: L a (1 + n_s . n_g) / 2")
    for mode, form in forms.items():
        if form.startswith("normalmap"):
            shadow = " times its shadowing term, tabulated over n_s . n_g" * (
                form == "normalmap_shadowed"
            )
            parts.append(f"{mode}: the same lune{shadow} (vertex normals = face normals)")
    mis = [f"{m} by MIS of the BSDF and the environment: {r}" for m, r in why_not.items()]
    if not forms:
        why = "; ".join(f"{m}: {r}" for m, r in why_not.items())
        return Decision("environment", "by MIS of the BSDF and the environment", why)
    choice = "constant, closed form for a Lambertian BSDF on a convex object (zero variance)"
    return Decision("environment", choice, "; ".join(parts + mis))


def _face_planes(mesh):
    """(unit normals, a point) of the non-degenerate faces, outward for CCW winding."""
    p = mesh.corner_positions
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1)
    keep = length > 0
    return n[keep] / length[keep, None], p[keep, 0]


def _lit_faces(light, normals, points) -> np.ndarray:
    """Faces a delta light reaches on a lone convex object (dot(n_g, w) > 0)."""
    if light.type == "point":
        return np.einsum("fi,fi->f", normals, np.asarray(light.position) - points) > 0
    return normals @ -np.asarray(light.direction, float) > 0


_POWER_KEY = {"point": "intensity", "directional": "irradiance", "constant": "radiance"}


def _power(light) -> np.ndarray:
    return np.asarray(getattr(light, _POWER_KEY[light.type]), float)


def _same_as(objects, mode_list) -> dict[str, str]:
    """mode -> the first earlier mode it cannot differ from (no object has a normal map)."""
    if any(obj.normal_map is not None for obj in objects):
        return {}
    out, first_flat = {}, None
    for mode in mode_list:
        entry = modes_registry.get(mode)
        if entry.changes_geometry or (entry.uses_normal_map is False and mode != "flat"):
            continue
        if first_flat is None:
            first_flat = mode
        else:
            out[mode] = first_flat
    return out


def sampling_weights(config: SceneConfig, objects, kept) -> dict:
    """Emitter-sampling weights for Mitsuba's `path`, which picks one emitter per bounce:
    uniformly, a key light among a fill, an environment and an emitting mesh is chosen a
    quarter of the time and the rest of its samples are noise. Weighted by the irradiance
    each can give a surface facing it (mean of RGB): directional E, point I / d^2 at the
    centre of the objects' bounds, constant pi L, an object's emission pi x its mean
    radiance (a bound: it lights only other surfaces). The estimate is unbiased for any
    positive weights; these only move samples to where the light is."""
    points = np.concatenate([o.mesh.positions for o in objects]) if objects else np.zeros((1, 3))
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    out = {}
    for i in kept:
        light = config.scene.lights[i]
        power = float(np.mean(_power(light)))
        if light.type == "point":
            power /= max(float(np.sum((np.asarray(light.position) - centre) ** 2)), 1e-30)
        elif light.type == "constant":
            power *= np.pi
        out[i] = power
    for obj in objects:
        if obj.emission is not None:
            out[f"object_{obj.index}"] = np.pi * float(np.mean(obj.emission))
    top = max(out.values(), default=0.0)
    return {k: max(w, 1e-6 * top) for k, w in out.items()} if top > 0 else {}


def full_plan(config: SceneConfig, mode_list: list[str] | None = None, command="render") -> Plan:
    """Mitsuba's `path` at depth 8, independent sampler, every light and mode: the reference."""
    lights = tuple(range(len(config.scene.lights)))
    outputs = _outputs(command)
    decisions = (
        Decision("visibility", "traced", "plan full: shadow rays and secondary rays everywhere"),
        Decision("depth", str(FULL_DEPTH), "plan full: Mitsuba's path, Russian roulette from 5"),
        Decision("lights", f"{len(lights)} by emitter sampling", "plan full: every light kept"),
        Decision("modes", "every mode rendered", "plan full"),
        Decision("outputs", ", ".join(outputs), _outputs_reason(command)),
        Decision("sampler", "independent", "plan full"),
    )
    return Plan("full", "path", FULL_DEPTH, "independent", lights, {}, {}, outputs, decisions)


def _outputs(command: str) -> tuple[str, ...]:
    return ("radiance", "first-hit normals") if command == "render" else ("radiance",)


def _outputs_reason(command: str) -> str:
    if command == "render":
        return "render writes the normal layers into the EXR and the preview"
    return f"{command} reads radiance only"


def make_plan(
    config: SceneConfig,
    objects: list,
    mode_list: list[str] | None = None,
    name: str = "auto",
    command: str = "render",
    spp: int | None = None,
) -> Plan:
    """The plan `name` ("auto" or "full") for a prepared scene and the modes to render at
    `spp` (default: the config's)."""
    mode_list = list(mode_list or config.scene.modes)
    if name == "full":
        return full_plan(config, mode_list, command)
    if name != "auto":
        raise ValueError(f"unknown plan {name!r}; use one of {PLANS}")
    decisions = []
    depth_setting = config.scene.render.max_depth
    geometry_modes = [m for m in mode_list if modes_registry.get(m).changes_geometry]
    lone_convex = len(objects) == 1 and objects[0].convex
    if len(objects) > 1:
        analytic, why = False, f"{len(objects)} objects: one can shadow or reflect onto another"
    elif not lone_convex:
        analytic, why = False, "object 0 is not convex: it can shadow and reflect onto itself"
    elif depth_setting != "auto" and int(depth_setting) < 2:
        analytic, why = False, f"render.max_depth {depth_setting}: no surface is lit at all"
    else:
        analytic, why = True, "one convex object: nothing can shadow it"
    if analytic:
        integrator, depth = "convex", 2
        decisions.append(Decision("visibility", "analytic, dot(n_g, w) > 0", why))
        extra = (
            f"; render.max_depth {depth_setting}: every later bounce escapes"
            if depth_setting != "auto"
            else ""
        )
        decisions.append(
            Decision("depth", "direct light only", f"nothing can be reflected onto it{extra}")
        )
    else:
        integrator = "path"
        depth = FULL_DEPTH if depth_setting == "auto" else int(depth_setting)
        decisions.append(Decision("visibility", "traced (shadow rays)", why))
        source = "render.max_depth auto" if depth_setting == "auto" else "render.max_depth"
        decisions.append(
            Decision("depth", f"{depth}", f"{source}; Mitsuba's path, Russian roulette from 5")
        )

    mode_depths, forms, why_not = {}, {}, {}
    polytope = None
    if analytic:
        forms, why_not = closed_forms(config, objects[0], mode_list)
        polytope, why_hit = first_hit.polytope(
            objects[0].mesh.positions.astype(np.float32), objects[0].mesh.faces
        )
        if polytope is not None:
            decisions.append(
                Decision(
                    "first hit",
                    f"analytic, {polytope.describe()}",
                    f"{why_hit}: a ray enters through the plane of largest entry t, no BVH; "
                    f"{FIRST_HIT_MEASURED}",
                )
            )
        else:
            decisions.append(Decision("first hit", "Embree (Mitsuba's ray_intersect)", why_hit))
    for mode in geometry_modes:  # the relief is concave: it shadows and lights itself
        mode_depths[mode] = FULL_DEPTH if depth_setting == "auto" else int(depth_setting)
        decisions.append(
            Decision(
                f"visibility ({mode})",
                f"traced (shadow rays), Mitsuba's path, depth {mode_depths[mode]}",
                f"mode {mode} renders other geometry than the mesh (a concave relief: it "
                "shadows and reflects onto itself)",
            )
        )
    kept, dropped = [], {}
    if analytic:
        normals, points = _face_planes(objects[0].mesh)
        seen = np.einsum("fi,fi->f", normals, np.asarray(config.scene.camera.origin) - points) > 0
    for i, light in enumerate(config.scene.lights):
        if not np.any(_power(light) > 0):
            dropped[i] = "zero power"
        elif (
            analytic
            and not geometry_modes  # a relief rises above the faces' planes
            and light.type != "constant"
            and not np.any(seen & _lit_faces(light, normals, points))
        ):
            dropped[i] = "shines only on faces the camera cannot see"
        else:
            kept.append(i)
    lights = config.scene.lights
    delta = [i for i in kept if lights[i].type != "constant"]
    env = [i for i in kept if lights[i].type == "constant"]
    parts = []
    if delta:
        how = "evaluated every sample" if analytic else "by Mitsuba's emitter sampling"
        parts.append(f"{len(delta)} delta light{'s' * (len(delta) != 1)} {how}")
    if env:
        parts.append("the environment as below" if analytic else "environment by MIS")
    reason = "; ".join(f"light {i} ({lights[i].type}) dropped: {r}" for i, r in dropped.items())
    weights = sampling_weights(config, objects, kept) if not analytic or geometry_modes else {}
    if len(weights) > 1:
        total = sum(weights.values())
        shares = ", ".join(
            f"{f'light {k}' if isinstance(k, int) else k.replace('_', ' ')} {w / total:.2f}"
            for k, w in weights.items()
        )
        parts.append(f"emitter sampling by irradiance ({shares})")
    decisions.append(
        Decision(
            "lights",
            "; ".join(parts) or "none",
            reason or ("delta lights: noise-free, no random choice" if analytic else "all kept"),
        )
    )
    if analytic:
        decisions.append(_environment_decision(forms, why_not, bool(env)))
    glossy = [o.index for o in objects if not is_lambertian(o)]
    if glossy:
        which = "object 0" if len(objects) == 1 else f"{len(glossy)} of {len(objects)} objects"
        how = (
            "glossy: delta lights through bsdf.eval, the environment by MIS, no Lambertian "
            "closed form"
            if analytic
            else "Mitsuba's path samples and evaluates its BSDF at every bounce"
        )
        decisions.append(Decision("material", f"principled ({which})", how))
    glowing = [o.index for o in objects if o.emission is not None]
    if glowing:
        listed = ", ".join(f"object {i}" for i in glowing)
        how = (
            "added at the camera ray's hit (a lone convex object cannot light itself)"
            if analytic
            else "Mitsuba's path: seen at every hit and sampled as a light"
        )
        decisions.append(Decision("emission", f"{listed}: an area light on the mesh", how))
    same = _same_as(objects, mode_list)
    if same:
        text = ", ".join(f"{m} same as {o}" for m, o in same.items())
        decisions.append(Decision("modes", text, "no normal map: rendered once"))
    else:
        decisions.append(Decision("modes", "every mode rendered", "each can differ"))
    outputs = _outputs(command)
    decisions.append(Decision("outputs", ", ".join(outputs), _outputs_reason(command)))
    cam = config.scene.camera
    spp = int(spp or config.scene.render.spp)
    sampler, why_sampler = sampler_decision(analytic, spp, cam.width * cam.height, command)
    decisions.append(Decision("sampler", sampler, why_sampler))
    return Plan(
        "auto",
        integrator,
        depth,
        sampler,
        tuple(kept),
        dropped,
        same,
        outputs,
        tuple(decisions),
        mode_depths,
        forms,
        polytope,
        weights,
    )
