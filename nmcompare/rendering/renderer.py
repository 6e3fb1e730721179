"""Render every shading mode of a scene with the same camera, lights, sampler and seed.

Besides radiance, each mode gets its world-space shading normal at the first hit,
computed here because a Python BSDF has no `sh_frame` for Mitsuba's `aov` integrator to
read. First-hit rays go through pixel centres (as a rasterizer samples), so these layers
line up with the OpenGL reference pixel for pixel.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nmcompare import modes as modes_registry
from nmcompare.core import budget
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import uv_to_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.core.provenance import package_versions
from nmcompare.io.outputs import deferred_signals
from nmcompare.rendering.plan import Plan, make_plan
from nmcompare.scene.build import JobScene, build_scene, sensor_dict
from nmcompare.scene.config import MAX_SPP, SceneConfig
from nmcompare.scene.groups import objects_of
from nmcompare.scene.prepare import PreparedObject, prepare_objects


@dataclass
class FirstHit:
    """What the ray through each pixel centre hits (mode-independent), row 0 at the top."""

    valid: np.ndarray  # (H, W) bool
    position: np.ndarray  # (H, W, 3) float32
    uv: np.ndarray  # (H, W, 2) float32, OpenGL convention
    geo_normal: np.ndarray  # (H, W, 3) float32
    object_id: np.ndarray  # (H, W) int32, -1 where nothing is hit
    prim_id: np.ndarray  # (H, W) int32, triangle index within the object, -1 on a miss


@dataclass
class ModeImage:
    mode: str
    radiance: np.ndarray  # (H, W, 3) float32, linear
    normal: np.ndarray  # (H, W, 3) float32, world-space shading normal (0 on a miss)
    seconds: float  # wall time of the radiance render, kernel compilation included
    nonfinite_normals: int = 0  # pixels whose normal was NaN/Inf, written as 0
    same_as: str | None = None  # the plan rendered it once, as this earlier mode
    geometry: str = ""  # a mode's own geometry and its cost (`displaced`: the relief)


def finite_normals(normals: np.ndarray) -> tuple[np.ndarray, int]:
    """Normals with non-finite pixels set to 0, and how many there were.

    Mitsuba's own `normalmap` frame is NaN where dp/du is parallel to the normal
    (`s = normalize(0)`); images stay NaN-free and the count is reported instead.
    """
    bad = ~np.isfinite(normals).all(axis=-1)
    if not bad.any():
        return normals, 0
    out = normals.copy()
    out[bad] = 0.0
    return out, int(bad.sum())


@dataclass
class RenderResult:
    config: SceneConfig
    objects: list[PreparedObject]
    modes: dict[str, ModeImage]
    first_hit: FirstHit
    spp: int
    seed: int
    max_depth: int
    variant: str
    versions: dict[str, str] = field(default_factory=dict)
    plan: Plan | None = None  # the effect plan used (nmcompare.rendering.plan)


def pixel_centre_rays(mi, sensor):
    """One ray per pixel through its centre, in row-major order (row 0 at the top)."""
    import drjit as dr

    size = sensor.film().crop_size()
    width, height = int(size[0]), int(size[1])
    index = dr.arange(mi.UInt32, width * height)
    x = mi.Float(index % width) + 0.5
    y = mi.Float(index // width) + 0.5
    film_pos = mi.Point2f(x / width, y / height)
    rays, _ = sensor.sample_ray(0.0, 0.5, film_pos, mi.Point2f(0.5, 0.5))
    return rays, (height, width)


def _object_ids(mi, si, shapes):
    """Per lane the index of the shape its first hit is on, len(shapes) for a miss: a
    gather by the shape's registry id (what a `ShapePtr` holds in a JIT variant), one
    lookup per pixel however many shapes there are."""
    import drjit as dr

    registry = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in shapes]
    table = np.full(max(registry, default=0) + 1, len(shapes), np.uint32)
    table[registry] = np.arange(len(shapes), dtype=np.uint32)
    key = dr.reinterpret_array(mi.UInt32, si.shape)
    known = si.is_valid() & (key < len(table))
    ids = dr.gather(mi.UInt32, mi.UInt32(table), key, known)
    return dr.select(known, ids, len(shapes))


def _image(values: np.ndarray, valid: np.ndarray, h: int, w: int) -> np.ndarray:
    values = np.where(valid[:, None], values, 0.0)
    return values.reshape(h, w, -1).astype(np.float32)


def first_hit(mi, scene, parts, sensor=None, groups=None) -> tuple[FirstHit, Callable]:
    """Trace one ray per pixel centre (of `sensor`, default the scene's); return the
    mode-independent layers and a function giving the world-space shading normals of a
    mode's `parts` at those same hits. `groups`: the objects of each shape, when a shape
    holds several (`JobScene.groups`): the layers number objects and their triangles.

    Callers hold SIGINT/SIGTERM/SIGHUP back around this, as around every Mitsuba pass
    (`outputs.deferred_signals`): the modes' shaders are Python, run by Dr.Jit while it
    traces a kernel, and an exception raised there by a signal handler comes out of
    `mi.render` as a RuntimeError (`drjit.custom(_RenderOp)`) and can leave Dr.Jit's
    state half-recorded (a fatal error at interpreter exit), not as the interrupt it is.

    With several parts each part's shading runs on its own pixels only (their rays
    compacted and traced again: the same hits), so the work is the pixels', not parts x
    pixels: a 64-primitive asset evaluated 64 shadings, each over every pixel under a mask,
    in one kernel per view."""
    import drjit as dr

    rays, (h, w) = pixel_centre_rays(mi, sensor or scene.sensors()[0])
    si = scene.ray_intersect(rays)
    object_id = _object_ids(mi, si, [shape for shape, _ in parts])
    dr.eval(object_id, si.p, si.uv, si.n, si.prim_index)  # one trace for the layers
    hit = _first_hit_layers(si, np.array(object_id, dtype=np.int64), len(parts), h, w, groups)

    def normals(mode_parts, which: str = "normal") -> np.ndarray:
        if len(mode_parts) == 1:
            valid = object_id == 0
            total = getattr(mode_parts[0][1], which)(si, valid)
        else:
            columns = [dr.zeros(mi.Float, h * w) for _ in range(3)]
            for k, (_, shading) in enumerate(mode_parts):
                lanes = dr.compress(object_id == k)
                if dr.width(lanes) == 0:
                    continue
                part_si = scene.ray_intersect(dr.gather(type(rays), rays, lanes))
                value = getattr(shading, which)(part_si, part_si.is_valid())
                for column, v in zip(columns, value, strict=True):
                    dr.scatter(column, v, lanes)
                dr.eval(columns)  # one kernel per part, sized by its pixels
            total = mi.Vector3f(*columns)
        return _image(np.array(total).T, hit.valid.ravel(), h, w)

    return hit, normals


def mode_normals(
    config: SceneConfig, objects: list[PreparedObject], modes: list[str], cache=None
) -> tuple[FirstHit, dict[str, dict[str, np.ndarray]]]:
    """First-hit normals of several modes without rendering radiance, as
    {mode: {"normal": ..., "mapped_normal": ...}} (see `scene.Shading`). All modes share
    one scene's hits; each mode's BSDFs are evaluated at them.

    `cache` (a dict the caller keeps, for several cameras on the same objects, lights and
    modes): the scene and each mode's bound BSDFs are built once and reused; the camera
    comes from `config` every time.
    """

    mi = load_mitsuba(config.scene.render.variant)
    with deferred_signals():  # Python shaders run inside Dr.Jit's tracing (see `first_hit`)
        return _mode_normals(mi, config, objects, modes, cache)


def _mode_normals(mi, config, objects, modes, cache):
    shared = cache is not None
    cache = cache if shared else {}
    if "job" not in cache:
        cache["job"] = JobScene(mi, config, objects)
    job = cache["job"]
    sensor = mi.load_dict(sensor_dict(mi, config)) if shared else None  # this call's camera
    hit, normals = first_hit(mi, job.scene, job.use("flat"), sensor, job.groups)
    out = {}
    for mode in modes:
        parts = job.use(mode)
        out[mode] = {key: normals(parts, key) for key in ("normal", "mapped_normal")}
    return hit, out


def render_passes(
    mi,
    scene,
    spp: int,
    seed: int,
    max_pass_samples: int | None = None,
    integrator=None,
    sensor=None,
):
    """Radiance of `scene` at `spp`, rendered in the passes `budget.plan_passes` plans, as
    float32 (H, W, C). One pass is exactly `mi.render(scene, spp=spp, seed=seed)`; several
    are averaged in float64, weighted by their spp, each with its `budget.pass_seed`.
    `integrator`: instead of the scene's own (a `JobScene` renders every mode in one scene);
    `sensor`: instead of the scene's camera (another view of the same scene).
    """
    import drjit as dr

    size = (scene.sensors()[0] if sensor is None else sensor).film().crop_size()
    view = {} if sensor is None else {"sensor": sensor}
    pixels = int(size[0]) * int(size[1])
    limit = budget.MAX_PASS_SAMPLES if max_pass_samples is None else max_pass_samples
    plan = budget.plan_passes(pixels, spp, limit)
    total = None
    for k, n in enumerate(plan):
        with deferred_signals():  # a signal lands between passes (see `first_hit`)
            image = mi.render(scene, spp=n, seed=budget.pass_seed(seed, k), integrator=integrator,
                              **view)  # fmt: skip
            dr.eval(image)
            dr.sync_thread()
        if len(plan) == 1:
            return np.array(image, dtype=np.float32)
        weighted = np.array(image, dtype=np.float64)
        del image
        weighted *= n
        if total is None:
            total = weighted
        else:
            total += weighted
            del weighted
    total /= spp
    return total.astype(np.float32)


def render(
    config: SceneConfig,
    modes: list[str] | None = None,
    spp: int | None = None,
    on_mode_start: Callable[[str], None] | None = None,
    on_mode_done: Callable[[ModeImage], None] | None = None,
    objects: list[PreparedObject] | None = None,
    plan: str | Plan = "auto",
    max_pass_samples: int | None = None,
) -> RenderResult:
    """Render `modes` and their first-hit normals.

    The job's memory is estimated first (`nmcompare.core.budget`) and refused, before any
    Mitsuba work, when it cannot fit; a mode the plan finds identical to an earlier one is
    rendered once.

    Parameters
    ----------
    config : SceneConfig
        The scene (`nmcompare.load_scene`).
    modes : list of str, optional
        Shading modes (default: the scene's `modes`); see `nmcompare.modes.NAMES`.
    spp : int, optional
        Samples per pixel (default: the scene's `render.spp`).
    on_mode_start, on_mode_done : callable, optional
        Called with a mode's name before it renders and with its `ModeImage` after.
    objects : list of PreparedObject, optional
        `nmcompare.prepare(config)`, when the caller has it already.
    plan : str or Plan
        "auto" (simulate only what the scene calls for), "full" (Mitsuba's path at depth
        8, every effect on) or a `Plan`.
    max_pass_samples : int, optional
        Overrides `budget.MAX_PASS_SAMPLES` (tests).

    Returns
    -------
    RenderResult
        Per mode the radiance (H, W, 3) float32, its shading normals and seconds; the
        first-hit layers (position, uv, ids); the spp rendered, seed, depth and plan.
    """
    settings = config.scene.render
    modes = list(modes or config.scene.modes)
    spp = int(spp or settings.spp)
    if spp > MAX_SPP:
        raise UserError(
            f"{config.path}: spp {spp} is more than the supported {MAX_SPP}; "
            "use fewer samples per pixel."
        )
    budget.check_fits(budget.estimate_job(config, modes, spp, objects), str(config.path))
    if objects is None:
        objects = prepare_objects(config)
        budget.check_fits(budget.estimate_job(config, modes, spp, objects), str(config.path))
    if not isinstance(plan, Plan):
        plan = make_plan(config, objects, modes, plan, spp=spp)
    mi = load_mitsuba(settings.variant)
    images: dict[str, ModeImage] = {}
    hit = job = None
    for mode in modes:
        if on_mode_start:
            on_mode_start(mode)
        if mode in plan.same_as:
            same = images[plan.same_as[mode]]
            image = ModeImage(
                mode, same.radiance, same.normal, 0.0, same.nonfinite_normals, same.mode
            )
            images[mode] = image
            if on_mode_done:
                on_mode_done(image)
            continue
        own_geometry = modes_registry.get(mode).changes_geometry
        integrator = None
        with deferred_signals():  # Mitsuba builds Python plugins here (see `first_hit`)
            if own_geometry:  # its own meshes: a scene of its own
                scene, parts = build_scene(mi, config, objects, mode, plan=plan)
            else:  # every other mode shares the job's one scene: only the BSDFs differ
                if job is None:
                    job = JobScene(mi, config, objects, plan)
                scene, parts = job.scene, job.use(mode)
                integrator = job.integrator(mode)
        start = time.perf_counter()
        radiance = render_passes(mi, scene, spp, settings.seed, max_pass_samples, integrator)
        seconds = time.perf_counter() - start
        with deferred_signals():
            if own_geometry:
                _, normals = first_hit(mi, scene, parts)
            else:  # the shared layers (position, uv, ids): the meshes' own, traced once per job
                if hit is None:
                    hit, shared_normals = first_hit(mi, scene, parts, groups=job.groups)
                normals = shared_normals
            normal, bad = finite_normals(normals(parts))
        image = ModeImage(mode, np.ascontiguousarray(radiance[..., :3]), normal, seconds, bad)
        del radiance
        if own_geometry:
            image.geometry = geometry_cost(objects)
        images[mode] = image
        if on_mode_done:
            on_mode_done(image)
    if hit is None:  # only modes with their own geometry: the meshes' layers, traced here
        with deferred_signals():
            job = JobScene(mi, config, objects, plan)
            hit, _ = first_hit(mi, job.scene, job.use("flat"), groups=job.groups)
    return RenderResult(
        config=config,
        objects=objects,
        modes=images,
        first_hit=hit,
        spp=spp,
        seed=settings.seed,
        max_depth=plan.max_depth,
        variant=settings.variant,
        versions=package_versions(),
        plan=plan,
    )


def geometry_cost(objects: list[PreparedObject]) -> str:
    """Triangles, build seconds and memory of the relief meshes built for `objects`."""
    built = [r for r in (getattr(obj, "_relief", None) for obj in objects) if r is not None]
    if not built:
        return "no normal map: the mesh"
    tris = sum(len(r.faces) for r in built)
    seconds = sum(r.seconds for r in built)
    mib = sum(r.nbytes for r in built) / 2**20
    return f"{tris / 1e6:.2f}M tris, built in {seconds:.2f} s, {mib:.0f} MiB"


def _first_hit_layers(si, ids: np.ndarray, count: int, h: int, w: int, groups=None) -> FirstHit:
    valid = ids < count
    prim = np.where(valid, np.array(si.prim_index, dtype=np.int64), -1)
    object_id = np.where(valid, ids, -1)
    if groups is not None and valid.any():
        object_id[valid], prim[valid] = objects_of(groups, ids[valid], prim[valid])
    uv_mi = np.array(si.uv, dtype=np.float64).T
    return FirstHit(
        valid=valid.reshape(h, w),
        position=_image(np.array(si.p).T, valid, h, w),
        uv=_image(uv_to_mitsuba(uv_mi), valid, h, w),  # (u, 1 - v) is its own inverse
        geo_normal=_image(np.array(si.n).T, valid, h, w),
        object_id=object_id.astype(np.int32).reshape(h, w),
        prim_id=prim.astype(np.int32).reshape(h, w),
    )
