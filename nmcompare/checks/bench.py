"""`nmcompare bench`: what accuracy costs in time, per shading mode and effect plan.

For each mode and plan one Mitsuba scene is built and rendered in this process over a
sweep of spp (powers of 4, 1 to 1024; `--quick`: to 64 at a reduced image size), each
point with `seeds` independent seeds. Per render: wall seconds, split by Dr.Jit's kernel
history into kernel compilation (codegen + backend), kernel execution and the rest
(tracing: Python and other host work), and samples per second. Errors against

(a) the mode's reference: an independent render of plan `full` (Mitsuba's `path`, the
    independent sampler, seeds of its own), one per mode, shared by every plan's series of
    that mode (auto equals full in expectation: tests/test_plan.py); and
(b) the geometry truth, the mode named `TRUTH_MODE` under plan `full`, where the registry
    has it and the scene has a normal map (noise plus model bias);

as RMSE, relMSE, HDR-FLIP and bias (`nmcompare.core.metrics`), and the efficiency
1 / (seconds x MSE).

Each reference is `REF_SPP_FACTOR` x the sweep's largest spp (the stated budget), in at
least `REF_MIN_PASSES` independent passes, so its own MSE is measured from the spread of
its passes; that MSE is subtracted from every MSE measured against it, and a point whose
RMSE the reference cannot resolve (`equal_error.is_resolved`) is marked and left out of
the tables, which interpolate only inside measured points (`nmcompare.checks.equal_error`).

Warm renders: each scene is rendered once at 1 spp before its sweep; that first render
(where kernels are compiled or loaded from Dr.Jit's disk cache) is reported on its own
(`first_render` in the JSON) and is not a point of the sweep. Every sweep row records the
kernels it compiled (`kernels_compiled`, 0 when spp and seed changes reuse kernels).

References are cached (`ReferenceCache`) under a key of everything that changes the image.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nmcompare import modes as modes_registry
from nmcompare.checks import equal_error
from nmcompare.checks import truth_lights as truth_lights_mod
from nmcompare.checks.reference_cache import ReferenceCache
from nmcompare.core import meshes, metrics, provenance
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.core.provenance import package_versions
from nmcompare.core.signals import import_held
from nmcompare.core.tangents import METHODS, compute_tangents
from nmcompare.data import MESHES, SCENES
from nmcompare.io.mesh_files import load_mesh_file
from nmcompare.io.outputs import deferred_signals
from nmcompare.rendering.plan import make_plan
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import load_object_mesh, prepare_objects

SWEEP_MAX_SPP = 1024
QUICK_MAX_SPP = 64
QUICK_SIZE = 128  # --quick renders at most this many pixels on the longer side
MIN_SEEDS = 4
TRUTH_MODE = "displaced"  # the relief as geometry: error (b) is against it
TRUTH_PLAN = "full"
REF_PLAN = "full"  # every mode's reference: Mitsuba's path, independent sampler
REF_SPP_FACTOR = 16  # a reference's spp: this many times the sweep's largest spp
REF_MIN_PASSES = 4  # independent passes of a reference, so its own variance is measured
MAX_LANES = 1 << 21  # samples per render pass (memory: Dr.Jit's wavefront holds all)
WARM_SEED = 0xFFFF0000
REF_STREAM = 255  # seed streams of the references (sweep points use 1, 2, ...)
TRUTH_REF_STREAM = 253
TRUTH_ONES_STREAM = 254


def sweep_spps(quick: bool) -> list[int]:
    top = QUICK_MAX_SPP if quick else SWEEP_MAX_SPP
    return [4**k for k in range(round(math.log(top, 4)) + 1)]


def _seed(stream: int, seed: int, part: int) -> int:
    """Distinct uint32 seeds for every (sweep point, seed, pass): stream < 253 for a sweep
    point, seed and pass < 4096."""
    return (stream << 24) | (seed << 12) | part


def reference_seed(stream: int, part: int) -> int:
    """The seed of a reference's pass `part` (< 2^24): its own stream, no sweep's."""
    return (stream << 24) | part


def _seed_ranges(value) -> list | None:
    """A cache entry's `seed_ranges` if it is a short list of [first, count] uint32 pairs
    (an entry is data from strangers: anything else is ignored)."""
    if not isinstance(value, list) or not 0 < len(value) <= 64:
        return None
    for pair in value:
        if not (isinstance(pair, list) and len(pair) == 2):
            return None
        if not all(type(v) is int and 0 <= v < 2**32 for v in pair):
            return None
    return value


def expand_seeds(ranges) -> list[int]:
    """The seeds of a list of [first, count] ranges (`seed_ranges` in the JSON)."""
    return [first + i for first, count in ranges for i in range(count)]


# --------------------------------------------------------------------------- timing


@dataclass
class Timing:
    wall: float
    codegen: float
    backend: float
    execution: float
    kernels: int
    compiled: int  # JIT kernels that were not a cache hit

    @property
    def compile(self) -> float:
        return self.codegen + self.backend

    @property
    def tracing(self) -> float:
        return max(0.0, self.wall - self.compile - self.execution)


def timed_pass_spp(spp: int, pixels: int) -> int:
    """The spp of each pass of a render of `spp` (a power of 2 dividing it)."""
    cap = max(1, MAX_LANES // max(1, pixels))
    cap = 1 << (cap.bit_length() - 1)
    return min(spp, cap) if spp % min(spp, cap) == 0 else 1


def timed_render(mi, scene, spp: int, seeds: list[int]) -> tuple[np.ndarray, Timing]:
    """Render `scene` at `spp` in len(seeds) equal passes (their mean), timed, with the
    kernel history of the whole render."""
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # clears it
    per = spp // len(seeds)
    total = None
    start = time.perf_counter()
    for seed in seeds:
        with deferred_signals():  # a signal lands between passes (renderer.first_hit)
            image = mi.render(scene, spp=per, seed=seed)
            dr.eval(image)
            dr.sync_thread()
        part = np.array(image, dtype=np.float64)[..., :3]
        total = part if total is None else total + part
    wall = time.perf_counter() - start
    history = dr.kernel_history()
    jit = [k for k in history if str(k.get("type", "")).endswith("JIT")]
    ms = 1e-3
    timing = Timing(
        wall=wall,
        codegen=ms * sum(k.get("codegen_time", 0.0) for k in jit),
        backend=ms * sum(k.get("backend_time", 0.0) for k in jit),
        execution=ms * sum(k.get("execution_time", 0.0) for k in history),
        kernels=len(jit),
        compiled=sum(1 for k in jit if not k.get("cache_hit", 1)),
    )
    return (total / len(seeds)).astype(np.float32), timing


# --------------------------------------------------------------------------- hashing


def scene_hash(config, objects) -> str:
    """SHA-256 of the config text and every texel and mesh byte the scene renders."""
    h = hashlib.sha256(config.text.encode())
    for obj in objects:
        for array in (
            obj.mesh.positions,
            obj.mesh.normals,
            obj.mesh.uvs,
            obj.mesh.faces,
            obj.tangents,
            *obj.images(),
        ):
            if array is not None:
                a = np.ascontiguousarray(array)
                h.update(f"{a.dtype}{a.shape}".encode())
                h.update(a.tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------- references


def reference_parts(config, s_hash: str, mode: str, plan: str, versions: dict) -> dict:
    """Everything that changes a reference image: its cache key's parts (the config as
    benched, `bench_config`; `s_hash` its `scene_hash`)."""
    cam = config.scene.camera
    return {
        "scene": s_hash,
        "size": [cam.width, cam.height],
        "mode": mode,
        "plan": plan,
        "variant": config.scene.render.variant,
        "versions": {k: versions[k] for k in ("nmcompare", "mitsuba", "drjit")},
    }


def reference_entry(config, mode: str, plan: str, quick: bool) -> tuple[str, dict, tuple]:
    """(cache key, key parts, image shape) of the reference `run_bench` looks up for a
    mode and plan of `config` (tools/fuzz.py places entries there)."""
    config = bench_config(config, quick)
    parts = reference_parts(
        config, scene_hash(config, prepare_objects(config)), mode, plan, package_versions()
    )
    cam = config.scene.camera
    return ReferenceCache.key(parts), parts, (cam.height, cam.width, 3)


@dataclass
class Reference:
    mode: str
    plan: str
    image: np.ndarray
    spp: int
    rmse: float  # its own noise, from the variance between its passes
    predicted_rmse: float  # sqrt(1-spp variance / spp)
    cached: bool
    seconds: float
    seed_ranges: list  # [[first seed, count]] of its passes
    flip_parameters: dict | None = None
    smallest_error: float = float("nan")  # the smallest error measured against it
    shared_by: list = field(default_factory=list)  # the series measured against it
    resolved: tuple[int, int] = (0, 0)  # points resolved, points measured against it
    ok: bool = True  # it resolves every full-series point (without one: a point per series)

    def summary(self) -> dict:
        ratio = self.rmse / self.smallest_error if self.smallest_error > 0 else float("nan")
        return {
            "mode": self.mode,
            "plan": self.plan,
            "spp": self.spp,
            "rmse": self.rmse,
            "predicted_rmse": self.predicted_rmse,
            "smallest_error": self.smallest_error,
            "ratio": ratio,
            "ok": self.ok,
            "resolved": list(self.resolved),
            "shared_by": list(self.shared_by),
            "seed_ranges": self.seed_ranges,
            "cached": self.cached,
            "seconds": self.seconds,
        }


def own_rmse(passes: list[np.ndarray]) -> float:
    """A reference's own RMSE, the mean of `passes` independent renders: the per-pixel
    variance between them (ddof 1, averaged over pixels) over their count, square-rooted."""
    return math.sqrt(metrics.seed_variance(passes) / len(passes))


def reference_passes(sweep_max_spp: int, pixels: int) -> tuple[int, int]:
    """(spp per pass, passes) of a reference: REF_SPP_FACTOR x the sweep's largest spp
    (a power of 2), in passes that fit MAX_LANES, at least REF_MIN_PASSES of them. Its RMSE
    is then 1 / sqrt(REF_SPP_FACTOR) of the full series' at its largest spp."""
    spp = REF_SPP_FACTOR * sweep_max_spp
    per = min(timed_pass_spp(spp, pixels), max(1, spp // REF_MIN_PASSES))
    return per, max(REF_MIN_PASSES, spp // per)


# --------------------------------------------------------------------------- the sweep


@dataclass
class Series:
    mode: str
    plan: str
    scene: object
    first_render: Timing | None = None


@dataclass
class BenchResult:
    header: dict
    rows: list[dict]
    points: list[dict]
    references: list[dict]
    skipped: dict[str, str]  # "mode/plan" or "truth" -> reason
    first_renders: dict[str, dict]
    tangents: dict | None = None
    tables: dict = field(default_factory=dict)
    truth_lights: dict = field(default_factory=dict)  # `nmcompare.checks.truth_lights.compare`


class Progress:
    """What `run_bench` reports as it goes (a no-op by default)."""

    def add(self, units: float) -> None: ...
    def advance(self, units: float, text: str = "") -> None: ...
    def log(self, text: str) -> None: ...


def bench_config(config, quick: bool, size: int | None = None):
    """The config as benched: the image shrunk to `size` pixels on its longer side (--quick:
    QUICK_SIZE), never enlarged."""
    target = size or (QUICK_SIZE if quick else None)
    if target is None:
        return config
    cam = config.scene.camera
    scale = min(1.0, target / max(cam.width, cam.height))
    if scale == 1.0:
        return config
    size = {"width": max(1, round(cam.width * scale)), "height": max(1, round(cam.height * scale))}
    camera = cam.model_copy(update=size)
    scene = config.scene.model_copy(update={"camera": camera})
    return type(config)(scene, config.path, config.text, list(config.notes))


def run_bench(
    config,
    modes: list[str] | None = None,
    plans: tuple[str, ...] = ("auto", "full"),
    quick: bool = False,
    seeds: int = MIN_SEEDS,
    cache: ReferenceCache | None = None,
    progress: Progress | None = None,
    spps: list[int] | None = None,
    objects=None,
    flip: bool = True,
    tangents: bool = True,
    truth_lights: bool = True,
    size: int | None = None,
) -> BenchResult:
    """The whole benchmark in this process; see the module docstring. `size`: the image's
    longer side (default: the scene's; --quick: QUICK_SIZE)."""

    if seeds < MIN_SEEDS:
        raise UserError(
            f"--seeds {seeds} is too few to estimate variance and bias; use at least {MIN_SEEDS}."
        )
    progress = progress or Progress()
    cache = cache or ReferenceCache()
    cache.check()
    config = bench_config(config, quick, size)
    objects = objects if objects is not None else prepare_objects(config)
    modes = list(modes or config.scene.modes)
    spps = list(spps or sweep_spps(quick))
    mi = load_mitsuba(config.scene.render.variant)
    cam = config.scene.camera
    pixels = cam.width * cam.height
    vers = package_versions()
    s_hash = scene_hash(config, objects)

    def ref_parts(mode, plan):
        return reference_parts(config, s_hash, mode, plan, vers)

    def build(mode, plan_name):
        """Each mode gets the plan of its own scene (a geometry-changing mode elsewhere in
        the list must not take the analytic visibility from the others)."""
        plan = make_plan(config, objects, [mode], plan_name, command="bench")
        with deferred_signals():
            return build_scene(mi, config, objects, mode, plan=plan)[0]

    def point_images(scene, spp, stream, label):
        """[(image, timing, [first seed, passes])] per seed of one sweep point."""
        per = timed_pass_spp(spp, pixels)
        out = []
        for k in range(seeds):
            parts = [_seed(stream, k, j) for j in range(spp // per)]
            out.append((*timed_render(mi, scene, spp, parts), [parts[0], len(parts)]))
            progress.advance(spp, label)
        return out

    def reference(mode, plan_name, scene, var1, stream) -> Reference:
        """The reference of `mode` under `plan_name`: REF_SPP_FACTOR x the sweep's largest
        spp in passes of seed stream `stream`, cached."""
        per, n_passes = reference_passes(spps[-1], pixels)
        spp = per * n_passes
        parts = ref_parts(mode, plan_name)
        key = ReferenceCache.key(parts)
        found = cache.get(key, spp, parts, (cam.height, cam.width, 3))
        if isinstance(found, str):  # an entry that is not used: a miss that says why
            progress.log(
                f"reference {mode}/{plan_name}: the cached entry {cache.path(key)} is not used "
                f"({found}); rendering it again"
            )
            found = None
        if found is not None:
            image, meta = found
            progress.log(
                f"reference {mode}/{plan_name}: cached ({meta['spp']} spp, RMSE {meta['rmse']:.3g})"
            )
            ranges = _seed_ranges(meta.get("seed_ranges")) or [
                [reference_seed(stream, 0), n_passes]
            ]
            ref = Reference(
                mode, plan_name, image, meta["spp"], meta["rmse"], meta["predicted_rmse"],
                True, 0.0, ranges,
            )  # fmt: skip
        else:
            progress.add(spp)
            passes, start = [], time.perf_counter()
            for j in range(n_passes):
                image, _ = timed_render(mi, scene, per, [reference_seed(stream, j)])
                passes.append(image)
                progress.advance(per, f"reference {mode}/{plan_name}")
            seconds = time.perf_counter() - start
            image = np.mean(np.stack(passes), axis=0, dtype=np.float64).astype(np.float32)
            own = own_rmse(passes)
            predicted = math.sqrt(var1 / spp)
            ranges = [[reference_seed(stream, 0), n_passes]]
            meta = {"spp": spp, "rmse": own, "predicted_rmse": predicted, "seed_ranges": ranges}
            cache.put(key, image, meta, parts)
            cache.rendered += 1
            progress.log(
                f"reference {mode}/{plan_name}: rendered {spp} spp in {seconds:.1f} s, "
                f"RMSE {own:.3g} (1-spp variance predicts {predicted:.3g})"
            )
            ref = Reference(mode, plan_name, image, spp, own, predicted, False, seconds, ranges)
        ref.flip_parameters = metrics.flip_parameters(ref.image) if flip else None
        return ref

    # The series, in order; identical modes (plan.same_as) are skipped with the reason.
    skipped: dict[str, str] = {}
    series: list[Series] = []
    for mode in modes:
        for plan_name in plans:
            same = make_plan(config, objects, modes, plan_name, command="bench").same_as
            if mode in same:
                skipped[f"{mode}/{plan_name}"] = f"same as {same[mode]} (no normal map)"
                continue
            series.append(Series(mode, plan_name, build(mode, plan_name)))
    series_modes = list(dict.fromkeys(s.mode for s in series))
    ref_units = REF_SPP_FACTOR * spps[-1]
    progress.add(len(series) * sum(spps) * seeds + len(series_modes) * ref_units)

    # The geometry truth, where there is one.
    truth: Reference | None = None
    if TRUTH_MODE not in modes_registry.REGISTRY:
        skipped["truth"] = f"no mode named {TRUTH_MODE} in the registry"
    elif not any(obj.normal_map is not None for obj in objects):
        skipped["truth"] = "the scene has no normal map: there is no relief to be true to"
    else:
        truth_scene = build(TRUTH_MODE, TRUTH_PLAN)
        timed_render(mi, truth_scene, 1, [WARM_SEED])
        ones = point_images(truth_scene, 1, TRUTH_ONES_STREAM, f"{TRUTH_MODE} 1 spp")
        truth_var1 = metrics.seed_variance([im for im, _, _ in ones])
        truth = reference(TRUTH_MODE, TRUTH_PLAN, truth_scene, truth_var1, TRUTH_REF_STREAM)

    rows: list[dict] = []
    points: list[dict] = []
    refs: list[Reference] = [truth] if truth else []
    first: dict[str, dict] = {}
    for mode in series_modes:
        # The mode's reference: plan full, shared by the mode's series; its 1-spp variance
        # (for the predicted RMSE) from full's first sweep point, rendered once.
        of_mode = [s for s in series if s.mode == mode]
        full = next((s for s in of_mode if s.plan == REF_PLAN), None)
        ref_scene = full.scene if full is not None else build(mode, REF_PLAN)
        _, ref_warm = timed_render(mi, ref_scene, 1, [WARM_SEED])
        ones = point_images(ref_scene, spps[0], 1, f"{mode}/{REF_PLAN} {spps[0]} spp")
        if full is None:
            progress.add(spps[0] * seeds)
        var1 = metrics.seed_variance([im for im, _, _ in ones]) * spps[0]
        ref = reference(mode, REF_PLAN, ref_scene, var1, REF_STREAM)
        refs.append(ref)
        for s in of_mode:
            label = f"{s.mode}/{s.plan}"
            ref.shared_by.append(label)
            # The full series' scene is the reference's: its first render was that one.
            warm = ref_warm if s is full else timed_render(mi, s.scene, 1, [WARM_SEED])[1]
            first[label] = {
                "seconds": warm.wall,
                "compile_seconds": warm.compile,
                "kernels_compiled": warm.compiled,
            }
            progress.log(
                f"{label}: first render {warm.wall:.2f} s ({warm.compile:.2f} s kernel "
                f"compilation, {warm.compiled} kernels compiled), not counted in the sweep"
            )
            results = {spps[0]: ones} if s is full else {}
            for i, spp in enumerate(spps):
                if spp not in results:
                    results[spp] = point_images(s.scene, spp, i + 1, f"{label} {spp} spp")
                point, point_rows = _measure(s, spp, results.pop(spp), ref, truth, pixels, flip)
                rows.extend(point_rows)
                points.append(point)
    for ref in refs:
        key = "rmse" if ref is not truth else "truth_rmse"
        resolved = key.replace("rmse", "resolved")
        against = [p for p in points if ref is truth or p["mode"] == ref.mode]
        errors = [p[key] for p in against if p[key]]
        ref.smallest_error = min(errors) if errors else float("nan")
        ref.resolved = (sum(bool(p[resolved]) for p in against), len(against))
        full_points = [p for p in against if p["plan"] == REF_PLAN]
        by_series: dict[str, bool] = {}
        for p in against:
            label = f"{p['mode']}/{p['plan']}"
            by_series[label] = by_series.get(label, False) or bool(p[resolved])
        ref.ok = all(p[resolved] for p in full_points) if full_points else all(by_series.values())
        if ref is truth:
            ref.shared_by = list(by_series)
    header = {
        "scene": str(config.path.name),
        "scene_hash": s_hash,
        "size": [cam.width, cam.height],
        "quick": quick,
        "size_option": size,
        "spps": spps,
        "seeds": seeds,
        "modes": modes,
        "plans": list(plans),
        "truth": TRUTH_MODE if truth else None,
        "machine": provenance.machine(),
        "versions": vers,
        "cache": str(cache.folder),
        "timing": "wall seconds per render, warm (first render per scene excluded); "
        "compile = codegen + backend, execution = kernel execution, tracing = the rest",
    }
    result = BenchResult(header, rows, points, [r.summary() for r in refs], skipped, first)
    result.tables = tables(points, spps, truth is not None)
    if "equal_error" not in result.tables:
        result.skipped["equal error"] = f"no {REF_PLAN} series: its errors are the targets"
    if tangents:
        result.tangents = tangent_costs(repeat=1 if quick else 3)
    if truth_lights and truth is not None:
        result.truth_lights = truth_lights_mod.compare(config, objects, quick, log=progress.log)
        if "skipped" in result.truth_lights:
            result.skipped["truth lights"] = result.truth_lights["skipped"]
    return result


def point_errors(images: list[np.ndarray], ref_image: np.ndarray, ref_rmse: float):
    """Errors of one sweep point's images (one per seed) against a reference of own RMSE
    `ref_rmse`: per seed, the MSE measured (`mse_raw`) and with the reference's MSE
    subtracted (`mse`, `rmse`); over the seeds, the subtracted MSE of their mean MSE,
    its RMSE, the spread of the seeds' RMSE, the bias (what the seeds' variance leaves)
    and whether the reference resolves the point (`equal_error.is_resolved`)."""
    ref_mse = ref_rmse**2
    raw = np.array([metrics.mse(image, ref_image) for image in images])
    per_seed = []
    for value in raw:
        mse = equal_error.noise_subtracted(value, ref_mse)
        per_seed.append({"mse_raw": float(value), "mse": mse, "rmse": math.sqrt(mse)})
    mse = equal_error.noise_subtracted(raw.mean(), ref_mse)
    rmse = math.sqrt(mse)
    seed_rmse = np.array([r["rmse"] for r in per_seed])
    summary = {
        "mse_raw": float(raw.mean()),
        "mse": mse,
        "rmse": rmse,
        "rmse_std": float(seed_rmse.std(ddof=1)) if len(seed_rmse) > 1 else None,
        "bias": metrics.bias(raw.mean(), metrics.seed_variance(images), ref_mse),
        "reference_rmse": float(ref_rmse),
        "resolved": equal_error.is_resolved(rmse, ref_rmse),
    }
    return per_seed, summary


def _measure(s: Series, spp, renders, own: Reference, truth, pixels, flip):
    """One sweep point: a row per seed and the point's summary over the seeds."""
    images = [im for im, _, _ in renders]
    refs = {"": own, "truth_": truth}
    errors = {p: point_errors(images, r.image, r.rmse) for p, r in refs.items() if r is not None}
    rows = []
    for k, (image, t, _) in enumerate(renders):
        row = {
            "mode": s.mode,
            "plan": s.plan,
            "spp": spp,
            "seed": k,
            "seconds": t.wall,
            "tracing_s": t.tracing,
            "compile_s": t.compile,
            "codegen_s": t.codegen,
            "backend_s": t.backend,
            "execution_s": t.execution,
            "kernels": t.kernels,
            "kernels_compiled": t.compiled,
            "samples_per_s": pixels * spp / t.wall if t.wall > 0 else None,
            "reference": f"{own.mode}/{own.plan}",
        }
        for prefix, ref in refs.items():
            keys = ("mse", "mse_raw", "rmse", "relmse", "flip", "efficiency")
            row.update({prefix + key: None for key in keys})
            if ref is None:
                continue
            e = errors[prefix][0][k]
            row.update({prefix + key: e[key] for key in ("mse", "mse_raw", "rmse")})
            row[prefix + "relmse"] = metrics.relmse(image, ref.image)
            if flip:
                row[prefix + "flip"] = metrics.flip_hdr(image, ref.image, ref.flip_parameters)
            if t.wall * e["mse"] > 0:
                row[prefix + "efficiency"] = 1.0 / (t.wall * e["mse"])
        rows.append(row)
    variance = metrics.seed_variance(images)
    point = {
        "mode": s.mode,
        "plan": s.plan,
        "spp": spp,
        "seeds": len(rows),
        "seed_ranges": [r for _, _, r in renders],
        "reference": f"{own.mode}/{own.plan}",
        "variance": variance,
        "kernels_compiled": sum(r["kernels_compiled"] for r in rows),
    }
    for key in ("seconds", "tracing_s", "compile_s", "execution_s", "samples_per_s"):
        point[key] = float(np.mean([r[key] for r in rows]))
    for prefix, ref in refs.items():
        keys = ("mse", "mse_raw", "rmse", "rmse_std", "reference_rmse", "resolved", "relmse")
        point.update({prefix + key: None for key in (*keys, "flip", "bias", "efficiency")})
        if ref is None:
            continue
        summary = errors[prefix][1]
        point.update({prefix + key: summary[key] for key in summary})
        point[prefix + "relmse"] = float(np.mean([r[prefix + "relmse"] for r in rows]))
        flips = [r[prefix + "flip"] for r in rows if r[prefix + "flip"] is not None]
        point[prefix + "flip"] = float(np.mean(flips)) if flips else None
        if point["seconds"] * summary["mse"] > 0:
            point[prefix + "efficiency"] = 1.0 / (point["seconds"] * summary["mse"])
    for r in rows:
        r["bias"], r["variance"] = point["bias"], variance
        r["truth_bias"] = point["truth_bias"]
        r["resolved"], r["truth_resolved"] = point["resolved"], point["truth_resolved"]
    return point, rows


# --------------------------------------------------------------------------- tables


def tables(points, spps: list[int], with_truth: bool) -> dict:
    """Equal-time and equal-error tables (`nmcompare.checks.equal_error`) against each
    mode's reference and, `with_truth`, against the truth."""
    out = {"equal_time": equal_error.equal_time(points)}
    ee = equal_error.equal_error(points, spps)
    if ee is not None:
        out["equal_error"] = ee
    if with_truth:
        out["equal_time_truth"] = equal_error.equal_time(points, "truth_rmse")
        ee = equal_error.equal_error(points, spps, "truth_rmse")
        if ee is not None:
            out["equal_error_truth"] = ee
    return out


# --------------------------------------------------------------------------- tangents


def _tangent_meshes():
    """(name, positions, normals, uvs, faces) of the cube, the mirrored panel and the
    hard-case scenes' meshes (world space, as rendered)."""

    cube = meshes.cube()
    out = [("cube", cube)]
    panel = MESHES / "mirrored_panel.obj"
    out.append(("mirrored_panel.obj", load_mesh_file(panel, str(panel), need_uvs=True).mesh))
    for path in sorted((SCENES / "hard").glob("*.yaml")):
        cfg = load_config(path)
        for i in range(len(cfg.scene.objects)):
            out.append((f"hard/{path.stem}", load_object_mesh(cfg, i)[0]))
    return out


def tangent_angles(reference: np.ndarray, other: np.ndarray) -> dict:
    """Angles (degrees) between per-corner tangents and the share of flipped signs, over
    corners where both tangents are defined."""
    a, b = reference.reshape(-1, 4).astype(np.float64), other.reshape(-1, 4).astype(np.float64)
    la, lb = np.linalg.norm(a[:, :3], axis=1), np.linalg.norm(b[:, :3], axis=1)
    ok = np.isfinite(la) & np.isfinite(lb) & (la > 0) & (lb > 0)
    if not ok.any():
        return {"corners": 0, "mean_deg": None, "p99_deg": None, "max_deg": None, "sign": None}
    cos = np.einsum("ij,ij->i", a[ok, :3], b[ok, :3]) / (la[ok] * lb[ok])
    deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return {
        "corners": int(ok.sum()),
        "mean_deg": float(deg.mean()),
        "p99_deg": float(np.percentile(deg, 99)),
        "max_deg": float(deg.max()),
        "sign": float(np.mean(np.sign(a[ok, 3]) != np.sign(b[ok, 3]))),
    }


def tangent_costs(repeat: int = 3) -> dict:
    """Seconds per tangent method on a 100k-triangle mirrored UV sphere
    (`meshes.mirrored_uv_sphere`) and the angle error of `face` and `vertex` against
    `mikktspace` on the cube, the mirrored panel and the hard-case meshes."""
    out: dict = {"seconds": {}, "triangles": None, "angles": []}
    pos, nrm, uv, faces = meshes.mirrored_uv_sphere(200, 250)
    out["triangles"] = len(faces)
    for method in METHODS:
        times = []
        for _ in range(repeat):
            start = time.perf_counter()
            compute_tangents(pos, nrm, uv, faces, method)
            times.append(time.perf_counter() - start)
        out["seconds"][method] = float(np.median(times))
    for name, mesh in _tangent_meshes():
        args = (mesh.positions, mesh.normals, mesh.uvs, mesh.faces)
        mikk = compute_tangents(*args, "mikktspace")
        for method in ("face", "vertex"):
            row = tangent_angles(mikk, compute_tangents(*args, method))
            out["angles"].append({"mesh": name, "method": method, **row})
    return out


# --------------------------------------------------------------------------- outputs


CSV_COLUMNS = (
    "mode", "plan", "spp", "seed", "seconds", "tracing_s", "compile_s", "codegen_s",
    "backend_s", "execution_s", "kernels", "kernels_compiled", "samples_per_s", "reference",
    "mse_raw", "mse", "rmse", "resolved", "relmse", "flip", "bias", "variance", "efficiency",
    "truth_mse_raw", "truth_mse", "truth_rmse", "truth_resolved", "truth_relmse", "truth_flip",
    "truth_bias",
)  # fmt: skip
"""`mse_raw`: against the reference as measured; `mse`, `rmse`: its own MSE subtracted;
`resolved`: whether the reference resolves the point (else no table uses it)."""


def write_csv(path, result: BenchResult) -> None:
    with open(path, "w", newline="") as f:
        for key in ("scene", "scene_hash", "size", "machine", "versions"):
            f.write(f"# {key}: {json.dumps(result.header[key], sort_keys=True)}\n")
        writer = csv.DictWriter(f, CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in result.rows:
            writer.writerow({k: ("" if row.get(k) is None else row[k]) for k in CSV_COLUMNS})


def _clean(value):
    """JSON without NaN (null instead)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def to_json(result: BenchResult) -> str:
    data = {
        "header": result.header,
        "rows": result.rows,
        "points": result.points,
        "references": result.references,
        "skipped": result.skipped,
        "first_render": result.first_renders,
        "tables": result.tables,
        "tangents": result.tangents,
        "truth_lights": result.truth_lights,
    }
    return json.dumps(_clean(data), indent=1)


def write_plot(path, result: BenchResult) -> None:
    """Error against seconds, log-log, resolved points only: against the mode's full
    reference dashed, against the truth solid; error bars: the spread over the seeds."""
    matplotlib = import_held("matplotlib")  # held: a half-made import breaks later ones
    matplotlib.use("Agg")
    plt = import_held("matplotlib.pyplot")
    from matplotlib.ticker import NullFormatter

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=100)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    labels = list(dict.fromkeys((p["mode"], p["plan"]) for p in result.points))
    mode_names = list(dict.fromkeys(m for m, _ in labels))
    for mode, plan in labels:  # a colour per mode, a marker per plan
        color = colors[mode_names.index(mode) % len(colors)]
        marker = "o" if plan == "auto" else "s"
        for prefix, style, name in (("", "--", "vs full"), ("truth_", "-", "vs truth")):
            pts = [
                p
                for p in result.points
                if (p["mode"], p["plan"]) == (mode, plan) and p.get(prefix + "resolved")
            ]
            if not pts:
                continue
            x = [p["seconds"] for p in pts]
            y = [p[prefix + "rmse"] for p in pts]
            err = [p[prefix + "rmse_std"] or 0.0 for p in pts]
            ax.errorbar(
                x, y, yerr=err, marker=marker, linestyle=style, markersize=3, capsize=2,
                color=color, label=f"{mode}/{plan} ({name})",
            )  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("seconds per render (warm)")
    ax.set_ylabel("RMSE")
    w, h = result.header["size"]
    ax.set_title(f"{result.header['scene']}, {w}x{h}: error against time", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


OUTPUT_FILES = ("bench.csv", "bench.json", "bench.png")


def write_outputs(outs, result: BenchResult) -> list[Path]:
    """Stage bench.csv, bench.json and bench.png in an `OutputSet` and commit them."""
    outs.stage("bench.csv", lambda temp: write_csv(temp, result))
    outs.stage("bench.json", lambda temp: Path(temp).write_text(to_json(result)))
    outs.stage("bench.png", lambda temp: write_plot(temp, result))
    return outs.commit()


def bench(
    config,
    modes: list[str] | None = None,
    plans: tuple[str, ...] = ("auto", "full"),
    quick: bool = False,
    seeds: int = MIN_SEEDS,
    cache: str | Path | None = None,
    size: int | None = None,
) -> BenchResult:
    """Error against seconds for every mode and plan, as `nmcompare bench` measures it.

    Parameters
    ----------
    config : SceneConfig
        The scene (`nmcompare.load_scene`).
    modes : list of str, optional
        Modes to sweep (default: the scene's).
    plans : tuple of str
        Effect plans to sweep, "auto" and/or "full".
    quick : bool
        spp up to 64 and the image at most 128 pixels on its longer side.
    seeds : int
        Independent seeds per point (at least 4: variance and bias are estimated from them).
    cache : str or Path, optional
        Folder of converged references (default: the user's cache folder).
    size : int, optional
        The image's longer side in pixels (default: the scene's; `quick`: 128).

    Returns
    -------
    BenchResult
        Every point (mode, plan, spp) with its seconds and errors, and the equal-time and
        equal-error tables.
    """
    if seeds < MIN_SEEDS:
        raise UserError(f"seeds {seeds} is too few to estimate variance; use at least {MIN_SEEDS}.")
    references = ReferenceCache(cache)
    references.check()
    objects = prepare_objects(bench_config(config, quick, size))
    return run_bench(
        config, modes, tuple(plans), quick, seeds, references, objects=objects, size=size
    )
