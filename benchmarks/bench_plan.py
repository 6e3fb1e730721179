"""Effect plan `auto` against `full` per mode: seconds and RMSE at equal spp.

For each mode of the scene: the median of N warm renders per plan, taken round robin
(so drift on a shared machine hits both alike); the RMSE of each plan at that spp
against a converged reference (`reference_images`: the convex integrator with the
`independent` sampler at --ref-spp, --ref-seeds seeds of its own; auto equals full in
expectation, tests/test_plan.py), less the reference's own noise (its MSE, estimated from
the spread of its seeds, is subtracted). Equal-error speed-ups are `nmcompare bench`'s:
measured inside its sweep's points against an independent `full` reference (a ratio from
one spp and the 1/spp model would extrapolate far past what was measured). Also the
camera-rays-only cost
(Mitsuba's `aov` integrator) for scale. `x CPU s` is the equal-spp ratio of process CPU
seconds (all Dr.Jit threads), which waits on a shared machine do not inflate.
`--samplers` compares samplers for `auto` at equal spp (RMSE and seconds): with the
environment in closed form the integrand left is the pixel footprint. `--profile` splits
a sample's CPU seconds per mode into stages (`STAGES`), round robin with the rest.
`--loop` measures what Mitsuba's render loop itself costs (`loop_overhead`).
`--stages` (alone) splits `auto`'s CPU seconds into cumulative stages over the camera-ray
floor, with each kernel's operation count (`stage_profile`).
`--first-hit` times the camera ray's hit (Embree against `first_hit`'s planes) on closed
convex meshes of 4 to 80 triangles (`first_hit_sizes`: where `first_hit.TEST_LIMIT` comes from).

    .venv/bin/python benchmarks/bench_plan.py [SCENE] [--size 256] [--spp 64]
        [--repeats 5] [--profile] [--samplers] [--loop] [--first-hit] [--stages]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))  # tests/polytopes.py: the convex meshes

from nmcompare.core.backend import load_mitsuba  # noqa: E402
from nmcompare.rendering.plan import make_plan  # noqa: E402
from nmcompare.scene.build import build_scene  # noqa: E402
from nmcompare.scene.config import load_config  # noqa: E402
from nmcompare.scene.prepare import prepare_objects  # noqa: E402

TARGETS = {"equal spp": 2.0}
CPU_SECONDS: list[float] = []  # process CPU seconds of each `render`, in call order


def render(mi, scene, spp, seed):
    import drjit as dr

    start, cpu = time.perf_counter(), time.process_time()
    image = mi.render(scene, spp=spp, seed=seed)
    dr.eval(image)
    dr.sync_thread()
    seconds = time.perf_counter() - start
    CPU_SECONDS.append(time.process_time() - cpu)
    return np.array(image, dtype=np.float64)[..., :3], seconds


def rmse(image, reference, ref_mse: float = 0.0):
    """RMSE against `reference`, less the reference's own noise (its MSE `ref_mse`)."""
    return float(np.sqrt(max(np.mean((image - reference) ** 2) - ref_mse, 0.0)))


def reference_images(mi, config, objects, mode, plan, args, chunk: int = 256):
    """(mean image, its MSE against the truth): the plan's integrator (auto: the convex
    one) with the independent sampler, --ref-seeds x --ref-spp samples per pixel in renders
    of at most `chunk` spp, each its own seed (a bounded wavefront); the MSE of the mean is
    the renders' per-pixel variance / their count."""
    spp = min(args.ref_spp, chunk)
    count = args.ref_seeds * -(-args.ref_spp // spp)
    sampler = {"type": "independent", "sample_count": spp}
    scene, _ = build_scene(mi, config, objects, mode, sampler=sampler, plan=plan)
    images = np.stack([render(mi, scene, spp, 9000 + k)[0] for k in range(count)])
    return images.mean(axis=0), float(np.mean(images.var(axis=0, ddof=1)) / count)


SAMPLERS = ("independent", "stratified", "multijitter", "ldsampler", "orthogonal")


def compare_samplers(mi, config, objects, modes, args):
    """RMSE at equal spp and seconds per sampler, plan auto, against an independent-sampler
    auto reference at --ref-spp (auto equals full: tests/test_plan.py)."""
    plan = make_plan(config, objects, modes)
    print(f"\nsamplers, plan auto, {args.spp} spp, RMSE over 4 seeds (seconds: median):")
    for mode in modes:
        reference, ref_mse = reference_images(mi, config, objects, mode, plan, args)
        scenes = {
            name: build_scene(
                mi,
                config,
                objects,
                mode,
                sampler={"type": name, "sample_count": args.spp},
                plan=plan,
            )[0]
            for name in SAMPLERS
        }
        for scene in scenes.values():
            render(mi, scene, args.spp, 0)
        errors = {name: [] for name in SAMPLERS}
        seconds = {name: [] for name in SAMPLERS}
        for k in range(4):
            for name, scene in scenes.items():
                image, t = render(mi, scene, args.spp, 1 + k)
                errors[name].append(rmse(image, reference, ref_mse))
                seconds[name].append(t)
        line = ", ".join(
            f"{n} {statistics.mean(errors[n]):.5f} / {statistics.median(seconds[n]):.3f} s"
            for n in SAMPLERS
        )
        print(f"  {mode:<11} {line}")


STAGES = ("rays, Embree", "camera rays", "+ albedo, n_s", "auto", "MIS, no env", "MIS")
"""--profile: camera ray and hit only, by Embree and by the plan's first hit (`first_hit`
where the plan takes it; every later stage uses the plan's); plus the closed forms' inputs
(albedo and shading normal: the texture lookups and the mode's frame); the plan's
integrator; the MIS integrator (`closed_form=None`) without and with the environment (its
BSDF-sample and env-sample half)."""


def profile_integrators(mi, plan, mode):
    """{stage: integrator} for `STAGES` (see there)."""
    import drjit as dr

    from nmcompare.rendering import polytope as first_hit
    from nmcompare.rendering.convex_integrator import convex_integrator

    class Stage(mi.SamplingIntegrator):
        def __init__(self, inputs: bool, polytope):
            super().__init__(mi.Properties())
            self.inputs, self.polytope, self.normal = inputs, polytope, None

        def bind(self, parts):
            self.normal = parts[0][1].normal

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if self.polytope is None:
                si = scene.ray_intersect(ray, mi.RayFlags.All, True, active)
            else:
                si = first_hit.ray_intersect(mi, scene.shapes()[0], self.polytope, ray, active)
            front = active & si.is_valid() & (dr.dot(si.n, -ray.d) > 0)
            value = mi.Spectrum(1.0)
            if self.inputs:
                albedo = scene.shapes()[0].bsdf().eval_diffuse_reflectance(si, front)
                value = albedo * dr.dot(self.normal(si, front), -ray.d)
            return dr.select(front, value, 0.0), active, []

        def aov_names(self):
            return []

        def to_string(self):
            return "Stage[]"

    class NoEnv(type(convex_integrator(mi))):
        def _environment(self, *args):
            return mi.Spectrum(0.0)

    return {
        "rays, Embree": Stage(False, None),
        "camera rays": Stage(False, plan.polytope),
        "+ albedo, n_s": Stage(True, plan.polytope),
        "auto": plan.integrator_dict(mi, mode),
        "MIS, no env": NoEnv(polytope=plan.polytope),
        "MIS": convex_integrator(mi, None, plan.polytope),
    }


def profile(mi, config, objects, modes, args):
    """Median process CPU seconds per mode and stage, round robin, and `full` for scale."""
    plans = {name: make_plan(config, objects, modes, name) for name in ("auto", "full")}
    scenes = {}
    for mode in modes:
        for stage, integrator in profile_integrators(mi, plans["auto"], mode).items():
            scenes[(mode, stage)] = build_scene(
                mi, config, objects, mode, integrator=integrator, plan=plans["auto"]
            )[0]
        scenes[(mode, "full")] = build_scene(mi, config, objects, mode, plan=plans["full"])[0]
    for scene in scenes.values():
        render(mi, scene, args.spp, 0)
    cpu = {key: [] for key in scenes}
    for r in range(args.repeats):
        for key, scene in scenes.items():
            render(mi, scene, args.spp, 100 + r)
            cpu[key].append(CPU_SECONDS[-1])
    print(f"\nprofile: process CPU seconds at {args.spp} spp (median of {args.repeats}):")
    print(f"{'mode':<11}" + "".join(f"{s:>14}" for s in (*STAGES, "full")))
    for mode in modes:
        row = "".join(f"{statistics.median(cpu[(mode, s)]):14.4f}" for s in (*STAGES, "full"))
        print(f"{mode:<11}{row}")


STAGE_LEVELS = (
    "loop",
    "+ camera ray",
    "+ plane hit",
    "+ surface interaction",
    "+ uv",
    "+ albedo",
    "+ normal map",
    "+ mode's normal",
)
"""--stages: cumulative pieces of `auto`'s work per sample, each an integrator that returns a
sum of what it computed (so nothing is dead code): the render loop and film (a constant);
the camera ray; the hit by the plan's planes (`first_hit.preliminary_intersection`, t
only); Mitsuba's surface interaction (the geometric normal: the mesh's index and vertex
gathers); its uv; the albedo texture; the normal map texture (modes that use one); the
mode's shading normal as the closed forms read it (`Shading.normal`: its frame, decode and
below-surface bend). Then `auto` itself adds the lights and the environment."""


def stage_integrators(mi, plan, objects):
    """{stage: integrator} for `STAGE_LEVELS` (see there)."""
    import drjit as dr

    from nmcompare.modes.base import normal_texture
    from nmcompare.modes.texture import texture
    from nmcompare.rendering import polytope as first_hit

    obj = objects[0]
    albedo = texture(mi, obj.albedo, obj.filter)
    normal_map = normal_texture(mi, obj) if obj.normal_map is not None else None

    class Stage(mi.SamplingIntegrator):
        def __init__(self, level: int):
            super().__init__(mi.Properties())
            self.level, self.normal = level, None

        def bind(self, parts):
            self.normal = parts[0][1].normal

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if self.level == 0:
                return mi.Spectrum(0.5), active, []
            value = ray.d.z
            if self.level >= 2:
                shape = mi.ShapePtr(scene.shapes()[0])
                pi = first_hit.preliminary_intersection(mi, shape, plan.polytope, ray, active)
                value = dr.select(pi.valid, pi.t, value)
            if self.level >= 3:
                si = pi.compute_surface_interaction(ray, mi.RayFlags.All, pi.valid)
                value += si.n.x
            if self.level >= 4:
                value += si.uv.x
            if self.level >= 5:
                value += albedo.eval(si, pi.valid).x
            if self.level >= 6 and normal_map is not None:
                value += normal_map.eval(si, pi.valid).y
            if self.level >= 7:
                value += self.normal(si, pi.valid).z
            return mi.Spectrum(value), active, []

        def aov_names(self):
            return []

        def to_string(self):
            return "Stage[]"

    return {name: Stage(level) for level, name in enumerate(STAGE_LEVELS)}


def stage_profile(mi, config, objects, modes, args):
    """Median process CPU seconds, round robin, of `STAGE_LEVELS` and `auto` per mode over
    the camera-ray floor (Mitsuba's `aov` integrator, depth only: Embree's hit), and each
    kernel's operation count (Dr.Jit's kernel history): on this backend the seconds follow
    the operations, a gather costing several."""
    import drjit as dr

    plan = make_plan(config, objects, modes, spp=args.spp)
    if plan.polytope is None:
        print("\nstages: the plan takes Embree's hit here, not the planes; nothing to split")
        return
    sampler = plan.sampler_dict(args.spp)
    floor = {"type": "aov", "aovs": "dd:depth"}
    scenes = {("-", "floor"): build_scene(mi, config, objects, modes[0], floor, sampler)[0]}
    for mode in modes:
        for stage, integrator in stage_integrators(mi, plan, objects).items():
            if stage == "+ normal map" and mode == "flat":
                continue
            scenes[(mode, stage)] = build_scene(
                mi, config, objects, mode, integrator=integrator, sampler=sampler, plan=plan
            )[0]
        scenes[(mode, "auto")] = build_scene(mi, config, objects, mode, plan=plan)[0]
    ops = {}
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    for key, scene in scenes.items():
        dr.kernel_history()
        render(mi, scene, args.spp, 0)
        jit = [k for k in dr.kernel_history() if str(k.get("type", "")).endswith("JIT")]
        ops[key] = max((k.get("operation_count", 0) for k in jit), default=0)
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    cpu = {key: [] for key in scenes}
    for r in range(args.repeats):
        for key, scene in scenes.items():
            render(mi, scene, args.spp, 100 + r)
            cpu[key].append(CPU_SECONDS[-1])
    floor_s = statistics.median(cpu[("-", "floor")])
    print(
        f"\nstages: process CPU seconds at {args.size}^2, {args.spp} spp (sampler "
        f"{plan.sampler}), median of {args.repeats}; x: over the camera-ray floor "
        f"(aov dd:depth, Embree) {floor_s:.4f} s, {ops[('-', 'floor')]} operations"
    )
    print(f"{'mode':<11} {'stage':<22} {'CPU s':>8} {'x floor':>8} {'+ CPU s':>8} {'ops':>6}")
    for mode in modes:
        last = None
        for (m, stage), values in cpu.items():
            if m != mode:
                continue
            c = statistics.median(values)
            step = f"{c - last:8.4f}" if last is not None else " " * 8
            print(f"{mode:<11} {stage:<22} {c:8.4f} {c / floor_s:8.2f} {step} {ops[(m, stage)]:6d}")
            last = c


def minimal_render(mi, scene, spp, seed):
    """`mi.render` of a `SamplingIntegrator` with only what a box filter of radius 0.5
    needs: the same sampler draws for positions (so the same image to float rounding),
    `sample_ray` without differentials, and one scatter-add of RGB / spp per sample into
    its own pixel (no alpha, no weight channel, no film). Timing only."""
    import drjit as dr

    sensor, integrator = scene.sensors()[0], scene.integrator()
    sampler = sensor.sampler().clone()
    sampler.set_sample_count(spp)
    sampler.set_samples_per_wavefront(spp)
    width, height = sensor.film().crop_size()
    sampler.seed(seed, width * height * spp)
    pixel = dr.arange(mi.UInt32, width * height * spp) // spp
    y = pixel // width
    position = mi.Vector2f(mi.Float(pixel - y * width), mi.Float(y)) + sampler.next_2d()
    scale = dr.rcp(mi.ScalarVector2f(width, height))
    ray, weight = sensor.sample_ray(0.0, 0.0, position * scale, mi.Point2f(0.5))
    value = integrator.sample(scene, sampler, ray, None, mi.Bool(True))[0] * weight
    image = dr.zeros(mi.Float, width * height * 3)
    for c in range(3):  # one kernel: a block_sum per channel would trace the sample 3 times
        dr.scatter_add(image, value[c] / spp, pixel * 3 + c)
    return mi.TensorXf(image, (height, width, 3))


def loop_overhead(mi, config, objects, modes, args):
    """Median seconds, round robin: Mitsuba's render loop with an integrator that returns
    a constant (sampler positions and camera ray then fall away: the film's scatter-add and
    develop), one that returns the camera ray's direction (positions, ray, film), the
    `aov` integrator (plus the hit and shading normal), and per mode the plan's
    integrator through `mi.render` and through `minimal_render`; `full` for the ratio."""
    import drjit as dr

    class Constant(mi.SamplingIntegrator):
        def __init__(self, use_ray: bool):
            super().__init__(mi.Properties())
            self.use_ray = use_ray

        def sample(self, scene, sampler, ray, medium=None, active=True):
            return mi.Spectrum(ray.d.z if self.use_ray else 0.5), active, []

        def aov_names(self):
            return []

        def to_string(self):
            return "Constant[]"

    plans = {name: make_plan(config, objects, modes, name) for name in ("auto", "full")}
    sampler = plans["auto"].sampler_dict(args.spp)
    mode = modes[0]

    def stock(scene):
        return lambda seed: mi.render(scene, spp=args.spp, seed=seed)

    calls = {}
    for name, integrator in (
        ("loop, constant", Constant(False)),
        ("loop + camera ray", Constant(True)),
        ("aov", {"type": "aov", "aovs": "nn:sh_normal"}),
    ):
        scene = build_scene(mi, config, objects, mode, integrator=integrator, sampler=sampler)
        calls[(mode, name)] = stock(scene[0])
    for mode in modes:
        auto = build_scene(mi, config, objects, mode, plan=plans["auto"])[0]
        calls[(mode, "auto")] = stock(auto)
        calls[(mode, "auto minimal")] = lambda seed, s=auto: minimal_render(mi, s, args.spp, seed)
        calls[(mode, "full")] = stock(build_scene(mi, config, objects, mode, plan=plans["full"])[0])

    def seconds(call, seed):
        start = time.perf_counter()
        dr.eval(call(seed))
        dr.sync_thread()
        return time.perf_counter() - start

    for call in calls.values():
        seconds(call, 0)
    times = {key: [] for key in calls}
    for r in range(args.repeats):
        for key, call in calls.items():
            times[key].append(seconds(call, 100 + r))
    t = {key: statistics.median(v) for key, v in times.items()}
    print(f"\nrender loop, sampler {plans['auto'].sampler}, median seconds of {args.repeats}:")
    for name in ("loop, constant", "loop + camera ray", "aov"):
        print(f"  {name:<18} {t[(modes[0], name)]:.3f} s ({modes[0]})")
    for m in modes:
        a, b, f = (t[(m, n)] for n in ("auto", "auto minimal", "full"))
        same = np.abs(np.array(calls[(m, "auto")](7)) - np.array(calls[(m, "auto minimal")](7)))
        print(
            f"  {m:<11} auto {a:.3f} s, auto minimal loop {b:.3f} s, full {f:.3f} s: "
            f"x at spp {f / a:.2f} -> {f / b:.2f} (same seed: max |difference| {same.max():.1e})"
        )


def first_hit_sizes(mi, config, args):
    """Median seconds, round robin, of an integrator that only finds the camera ray's hit
    and reads its surface interaction, by Embree and by `first_hit` (no triangle limit),
    on closed convex meshes of growing size; the first render's seconds (kernel compile,
    not cached across processes for a new mesh) and how often the two disagree."""
    import types

    import drjit as dr
    from polytopes import icosphere, octahedron, prism, random_hull, scaled, tetrahedron

    from nmcompare.core.meshes import cube
    from nmcompare.rendering import polytope as first_hit
    from nmcompare.scene.build import mitsuba_mesh, sensor_dict

    class Hit(mi.SamplingIntegrator):
        def __init__(self, polytope):
            super().__init__(mi.Properties())
            self.polytope = polytope

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if self.polytope is None:
                si = scene.ray_intersect(ray, mi.RayFlags.All, True, active)
            else:
                si = first_hit.ray_intersect(mi, scene.shapes()[0], self.polytope, ray, active)
            value = si.uv.x + si.n.x + si.sh_frame.n.y + mi.Float(si.prim_index)
            return mi.Spectrum(dr.select(si.is_valid(), value, -1.0)), active, []

        def aov_names(self):
            return []

        def to_string(self):
            return "Hit[]"

    radius = 3**0.5  # the cube's circumradius: the same screen size for every mesh
    meshes = {
        "tetrahedron": scaled(tetrahedron(), radius),
        "octahedron": scaled(octahedron(), radius),
        "triangular prism": scaled(prism(3), radius),
        "cube": cube(),
        "hexagonal prism": scaled(prism(6), radius),
        "icosahedron": scaled(icosphere(0), radius),
        "hull of 30 points": scaled(random_hull(30, 2), radius),
        "icosphere 1": scaled(icosphere(1), radius),
    }
    sampler = {"type": "independent", "sample_count": args.spp}
    calls, polytopes = {}, {}
    for name, mesh in meshes.items():
        polytope, _ = first_hit.polytope(mesh.positions.astype(np.float32), mesh.faces, 10**9)
        polytopes[name] = polytope
        bsdf = mi.load_dict({"type": "diffuse"})
        shape = mitsuba_mesh(mi, types.SimpleNamespace(index=0), bsdf, mesh)
        for how, poly in (("embree", None), ("planes", polytope)):
            scene = mi.load_dict(
                {
                    "type": "scene",
                    "integrator": Hit(poly),
                    "sensor": sensor_dict(mi, config, sampler),
                    "mesh": shape,
                }
            )
            calls[(name, how)] = scene

    def seconds(scene, seed):
        start = time.perf_counter()
        image = mi.render(scene, spp=args.spp, seed=seed)
        dr.eval(image)
        dr.sync_thread()
        return time.perf_counter() - start, np.array(image)[..., 0]

    first = {key: seconds(scene, 0) for key, scene in calls.items()}
    times = {key: [] for key in calls}
    for r in range(args.repeats):
        for key, scene in calls.items():
            times[key].append(seconds(scene, 100 + r)[0])
    print(f"\nfirst hit, {args.size}^2 at {args.spp} spp, median seconds of {args.repeats}:")
    for name, mesh in meshes.items():
        e, p = (statistics.median(times[(name, h)]) for h in ("embree", "planes"))
        differ = np.mean(np.abs(first[(name, "embree")][1] - first[(name, "planes")][1]) > 1e-4)
        print(
            f"  {name:<18} {len(mesh.faces):4d} triangles, {len(polytopes[name].normals):3d} "
            f"planes: embree {e:.3f} s, planes {p:.3f} s "
            f"(x {e / p:.2f}; first render {first[(name, 'planes')][0]:.2f} s against "
            f"{first[(name, 'embree')][0]:.2f} s; pixels differing > 1e-4: {differ:.4%})"
        )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "config", nargs="?", default=str(REPO / "nmcompare" / "data" / "scenes" / "cube.yaml")
    )
    parser.add_argument("--size", type=int, default=256, help="image width and height")
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--ref-spp", type=int, default=4096)
    parser.add_argument("--ref-seeds", type=int, default=2)
    parser.add_argument("--modes", default=None)
    parser.add_argument("--samplers", action="store_true")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--loop", action="store_true")
    parser.add_argument("--stages", action="store_true", help="only the per-stage profile")
    parser.add_argument("--first-hit", action="store_true")
    args = parser.parse_args(argv)
    config = load_config(args.config)
    config.scene.camera.width = config.scene.camera.height = args.size
    mi = load_mitsuba(config.scene.render.variant)
    import drjit as dr

    if args.first_hit:
        first_hit_sizes(mi, config, args)
        return 0
    objects = prepare_objects(config)
    modes = args.modes.split(",") if args.modes else list(config.scene.modes)
    if args.stages:
        stage_profile(mi, config, objects, modes, args)
        return 0
    print(
        f"{config.path.name}: {args.size}x{args.size}, {args.spp} spp, {args.repeats} warm "
        f"renders per plan and mode, round robin; {os.cpu_count()} cores, "
        f"{dr.thread_count()} Dr.Jit threads, mitsuba {mi.__version__}; reference: auto, "
        f"independent sampler, {args.ref_spp} spp x {args.ref_seeds} seeds, its noise subtracted"
    )
    plans = {name: make_plan(config, objects, modes, name) for name in ("auto", "full")}
    scenes = {
        (mode, name): build_scene(mi, config, objects, mode, plan=plan)[0]
        for mode in modes
        for name, plan in plans.items()
    }
    same = {"type": "independent", "sample_count": args.spp}  # auto with full's sampler
    for mode in modes:
        scenes[(mode, "auto/ind")] = build_scene(
            mi, config, objects, mode, sampler=same, plan=plans["auto"]
        )[0]
    aov, _ = build_scene(
        mi, config, objects, modes[0], integrator={"type": "aov", "aovs": "nn:sh_normal"}
    )
    for scene in [*scenes.values(), aov]:
        render(mi, scene, args.spp, 0)  # compile (or load) kernels
    times = {key: [] for key in scenes}
    cpu_times = {key: [] for key in scenes}
    errors = {key: [] for key in scenes}
    aov_times = []
    references = {
        mode: reference_images(mi, config, objects, mode, plans["auto"], args) for mode in modes
    }
    for r in range(args.repeats):
        for key, scene in scenes.items():
            image, seconds = render(mi, scene, args.spp, 100 + r)
            times[key].append(seconds)
            cpu_times[key].append(CPU_SECONDS[-1])
            errors[key].append(rmse(image, *references[key[0]]))
        aov_times.append(render(mi, aov, args.spp, 100 + r)[1])
    print(
        f"auto: the plan (sampler {plans['auto'].sampler}); auto/ind: the plan with full's "
        "independent sampler (the transport alone); x: full's seconds over auto's"
    )
    print(
        f"{'mode':<11} {'auto (s)':>9} {'ind (s)':>8} {'full (s)':>9} {'x at spp':>9} "
        f"{'x ind':>6} {'auto RMSE':>10} {'ind RMSE':>9} {'full RMSE':>10} "
        f"{'auto/aov':>9} {'x CPU s':>8} {'x CPU ind':>9}"
    )
    aov_median = statistics.median(aov_times)
    worst = {"equal spp": np.inf}
    for mode in modes:
        t = {n: statistics.median(times[(mode, n)]) for n in ("auto", "auto/ind", "full")}
        e = {n: statistics.mean(errors[(mode, n)]) for n in ("auto", "auto/ind", "full")}
        c = {n: statistics.median(cpu_times[(mode, n)]) for n in ("auto", "auto/ind", "full")}
        at_spp = t["full"] / t["auto"]
        worst["equal spp"] = min(worst["equal spp"], at_spp)
        print(
            f"{mode:<11} {t['auto']:9.3f} {t['auto/ind']:8.3f} {t['full']:9.3f} {at_spp:9.2f} "
            f"{t['full'] / t['auto/ind']:6.2f} {e['auto']:10.5f} {e['auto/ind']:9.5f} "
            f"{e['full']:10.5f} {t['auto'] / aov_median:9.2f} "
            f"{c['full'] / c['auto']:8.2f} {c['full'] / c['auto/ind']:9.2f}"
        )
    print(f"camera rays only (aov integrator): {aov_median:.3f} s")
    failed = False
    for name, target in TARGETS.items():
        ok = worst[name] >= target
        failed |= not ok
        print(
            f"worst speed-up {name}: {worst[name]:.2f} "
            f"(target {target:.1f}: {'ok' if ok else 'UNDER'})"
        )
    if args.profile:
        profile(mi, config, objects, modes, args)
    if args.samplers:
        compare_samplers(mi, config, objects, modes, args)
    if args.loop:
        loop_overhead(mi, config, objects, modes, args)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
