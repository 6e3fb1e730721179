"""`nmcompare bench`: what accuracy costs in time, per shading mode and effect plan.

For each mode and plan one Mitsuba scene is built and rendered in this process over a
sweep of spp (powers of 4, 1 to 1024; `--quick`: to 64 at a reduced image size), each
point with `seeds` independent seeds. Per render: wall seconds, split by Dr.Jit's kernel
history into kernel compilation (codegen + backend), kernel execution and the rest
(tracing: Python and other host work), and samples per second. Errors against

(a) the same mode and plan at high spp (noise only), and
(b) the geometry truth, the mode named `TRUTH_MODE` at high spp under plan `full`, where
    the registry has it and the scene has a normal map (noise plus model bias);

as RMSE, relMSE, HDR-FLIP and bias (`nmcompare.core.metrics`), and the efficiency
1 / (seconds x MSE).

Warm renders: each scene is rendered once at 1 spp before its sweep; that first render
(where kernels are compiled or loaded from Dr.Jit's disk cache) is reported on its own
(`first_render` in the JSON) and is not a point of the sweep. Every sweep row records the
kernels it compiled (`kernels_compiled`, 0 when spp and seed changes reuse kernels).

References are cached (`ReferenceCache`) under a key of everything that changes the
image; a reference's spp is chosen from the sweep's 1-spp variance (variance falls like
1/spp) so that its own RMSE is under `REF_RATIO` of the smallest error measured against
it, and the figure is checked after the sweep.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nmcompare import modes as modes_registry
from nmcompare.core import meshes, metrics, provenance
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.core.provenance import package_versions
from nmcompare.core.tangents import METHODS, compute_tangents
from nmcompare.data import MESHES, SCENES
from nmcompare.io.mesh_files import load_mesh_file
from nmcompare.io.outputs import atomic_write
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
REF_RATIO = 0.2  # a reference's RMSE must be under this share of the smallest error
REF_MARGIN = 1.25  # aim this much lower, since the 1-spp variance is itself an estimate
REF_MIN_PASSES = 4  # independent passes of a reference, so its own variance is measured
MAX_LANES = 1 << 21  # samples per render pass (memory: Dr.Jit's wavefront holds all)
BIAS_SIGNIFICANT = 0.5  # a bias floor counts (equal-error "never") from this share of RMSE
WARM_SEED = 0xFFFF0000


def sweep_spps(quick: bool) -> list[int]:
    top = QUICK_MAX_SPP if quick else SWEEP_MAX_SPP
    return [4**k for k in range(round(math.log(top, 4)) + 1)]


def _seed(stream: int, seed: int, part: int) -> int:
    """Distinct uint32 seeds for every (sweep point or reference, seed, pass)."""
    return (stream << 24) | (seed << 12) | part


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
            obj.albedo,
            obj.normal_map,
        ):
            if array is not None:
                a = np.ascontiguousarray(array)
                h.update(f"{a.dtype}{a.shape}".encode())
                h.update(a.tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------- references


def default_cache_dir() -> Path:
    try:
        import platformdirs

        return Path(platformdirs.user_cache_dir("nmcompare"))
    except ImportError:
        return Path.home() / ".cache" / "nmcompare"


class ReferenceCache:
    """Converged images on disk, one `.npz` per key; `rendered` and `hits` count lookups."""

    def __init__(self, folder: str | Path | None = None):
        self.folder = Path(folder) if folder is not None else default_cache_dir()
        self.folder = self.folder / "references"
        self.rendered = 0
        self.hits = 0

    def check(self) -> None:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise UserError(
                f"The reference cache folder '{self.folder}' cannot be created "
                f"({err.strerror}); choose another with --cache DIR."
            ) from None
        if not os.access(self.folder, os.W_OK):
            raise UserError(
                f"The reference cache folder '{self.folder}' is not writable; choose another "
                "with --cache DIR."
            )

    @staticmethod
    def key(parts: dict) -> str:
        return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:32]

    def get(self, key: str, spp: int) -> tuple[np.ndarray, dict] | None:
        """The cached image and its facts, if one of at least `spp` samples is there."""
        path = self.folder / f"{key}.npz"
        try:
            with np.load(path) as data:
                meta = json.loads(str(data["meta"]))
                if meta["spp"] < spp:
                    return None
                self.hits += 1
                return data["image"].astype(np.float32), meta
        except (OSError, KeyError, ValueError):
            return None

    def put(self, key: str, image: np.ndarray, meta: dict) -> None:
        def write(temp):
            with open(temp, "wb") as f:
                np.savez(f, image=image, meta=np.array(json.dumps(meta)))

        atomic_write(self.folder / f"{key}.npz", write)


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
    flip_parameters: dict | None = None
    smallest_error: float = float("nan")  # the smallest RMSE measured against it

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
            "ok": bool(ratio < REF_RATIO),
            "cached": self.cached,
            "seconds": self.seconds,
        }


def reference_spp(variance_1spp: float, smallest_error: float, pixels: int) -> tuple[int, int]:
    """Spp for a reference whose RMSE, sqrt(variance_1spp / spp), is REF_RATIO / REF_MARGIN
    of `smallest_error`, as (spp per pass, passes): a power-of-2 spp, at least
    REF_MIN_PASSES independent passes."""
    target = smallest_error * REF_RATIO / REF_MARGIN
    need = variance_1spp / max(target**2, 1e-30)
    per = timed_pass_spp(1 << 30, pixels)  # the largest pass that fits
    if need < REF_MIN_PASSES * per:
        per = 1 << max(0, math.ceil(math.log2(max(1.0, need / REF_MIN_PASSES))))
    return per, max(REF_MIN_PASSES, math.ceil(need / per))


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


class Progress:
    """What `run_bench` reports as it goes (a no-op by default)."""

    def add(self, units: float) -> None: ...
    def advance(self, units: float, text: str = "") -> None: ...
    def log(self, text: str) -> None: ...


def bench_config(config, quick: bool):
    """The config as benched: --quick shrinks the image to QUICK_SIZE on its longer side."""
    if not quick:
        return config
    cam = config.scene.camera
    scale = min(1.0, QUICK_SIZE / max(cam.width, cam.height))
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
) -> BenchResult:
    """The whole benchmark in this process; see the module docstring."""

    if seeds < MIN_SEEDS:
        raise UserError(
            f"--seeds {seeds} is too few to estimate variance and bias; use at least {MIN_SEEDS}."
        )
    progress = progress or Progress()
    cache = cache or ReferenceCache()
    cache.check()
    config = bench_config(config, quick)
    objects = objects if objects is not None else prepare_objects(config)
    modes = list(modes or config.scene.modes)
    spps = list(spps or sweep_spps(quick))
    mi = load_mitsuba(config.scene.render.variant)
    cam = config.scene.camera
    pixels = cam.width * cam.height
    vers = package_versions()
    s_hash = scene_hash(config, objects)

    def ref_key(mode, plan):
        return ReferenceCache.key(
            {
                "scene": s_hash,
                "size": [cam.width, cam.height],
                "mode": mode,
                "plan": plan,
                "variant": config.scene.render.variant,
                "versions": {k: vers[k] for k in ("nmcompare", "mitsuba", "drjit")},
            }
        )

    def build(mode, plan_name):
        """Each mode gets the plan of its own scene (a geometry-changing mode elsewhere in
        the list must not take the analytic visibility from the others)."""
        plan = make_plan(config, objects, [mode], plan_name, command="bench")
        return build_scene(mi, config, objects, mode, plan=plan)[0]

    def point_images(scene, spp, stream, label):
        per = timed_pass_spp(spp, pixels)
        out = []
        for k in range(seeds):
            parts = [_seed(stream, k, j) for j in range(spp // per)]
            out.append(timed_render(mi, scene, spp, parts))
            progress.advance(spp, label)
        return out

    def reference(mode, plan_name, scene, var1, smallest) -> Reference:
        per, n_passes = reference_spp(var1, smallest, pixels)
        spp = per * n_passes
        key = ref_key(mode, plan_name)
        found = cache.get(key, spp)
        if found is not None:
            image, meta = found
            progress.log(
                f"reference {mode}/{plan_name}: cached ({meta['spp']} spp, RMSE {meta['rmse']:.3g})"
            )
            ref = Reference(
                mode, plan_name, image, meta["spp"], meta["rmse"], meta["predicted_rmse"],
                True, 0.0,
            )  # fmt: skip
        else:
            progress.add(spp)
            passes, start = [], time.perf_counter()
            for j in range(n_passes):
                image, _ = timed_render(mi, scene, per, [_seed(255, 0, j)])
                passes.append(image)
                progress.advance(per, f"reference {mode}/{plan_name}")
            seconds = time.perf_counter() - start
            image = np.mean(np.stack(passes), axis=0, dtype=np.float64).astype(np.float32)
            own = math.sqrt(metrics.seed_variance(passes) / len(passes))
            predicted = math.sqrt(var1 / spp)
            cache.put(key, image, {"spp": spp, "rmse": own, "predicted_rmse": predicted})
            cache.rendered += 1
            progress.log(
                f"reference {mode}/{plan_name}: rendered {spp} spp in {seconds:.1f} s, "
                f"RMSE {own:.3g} (1-spp variance predicts {predicted:.3g})"
            )
            ref = Reference(mode, plan_name, image, spp, own, predicted, False, seconds)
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
    sweep_units = sum(spps) * seeds
    guess_ref = 25 * REF_MARGIN**2 * spps[-1]
    progress.add(len(series) * (sweep_units + guess_ref))

    # The geometry truth, where there is one.
    truth: Reference | None = None
    truth_var1 = None
    if TRUTH_MODE not in modes_registry.REGISTRY:
        skipped["truth"] = f"no mode named {TRUTH_MODE} in the registry"
    elif not any(obj.normal_map is not None for obj in objects):
        skipped["truth"] = "the scene has no normal map: there is no relief to be true to"
    else:
        truth_scene = build(TRUTH_MODE, TRUTH_PLAN)
        timed_render(mi, truth_scene, 1, [WARM_SEED])
        ones = point_images(truth_scene, 1, 254, f"{TRUTH_MODE} 1 spp")
        truth_var1 = metrics.seed_variance([im for im, _ in ones])
        truth = reference(
            TRUTH_MODE, TRUTH_PLAN, truth_scene, truth_var1, math.sqrt(truth_var1 / spps[-1])
        )

    rows: list[dict] = []
    points: list[dict] = []
    refs: list[Reference] = [truth] if truth else []
    first: dict[str, dict] = {}
    for s in series:
        label = f"{s.mode}/{s.plan}"
        _, warm = timed_render(mi, s.scene, 1, [WARM_SEED])
        first[label] = {
            "seconds": warm.wall,
            "compile_seconds": warm.compile,
            "kernels_compiled": warm.compiled,
        }
        progress.log(
            f"{label}: first render {warm.wall:.2f} s ({warm.compile:.2f} s kernel compilation, "
            f"{warm.compiled} kernels compiled), not counted in the sweep"
        )
        results = {spps[0]: point_images(s.scene, spps[0], 1, f"{label} {spps[0]} spp")}
        var1 = metrics.seed_variance([im for im, _ in results[spps[0]]]) * spps[0]
        own = reference(s.mode, s.plan, s.scene, var1, math.sqrt(var1 / spps[-1]))
        progress.add(-guess_ref)
        refs.append(own)
        for i, spp in enumerate(spps):
            if spp not in results:
                results[spp] = point_images(s.scene, spp, i + 1, f"{label} {spp} spp")
            point, point_rows = _measure(s, spp, results.pop(spp), own, truth, pixels, flip)
            rows.extend(point_rows)
            points.append(point)
    for ref in refs:
        key = "rmse" if ref is not truth else "truth_rmse"
        measured = [
            r[key]
            for r in rows
            if (ref is truth or (r["mode"], r["plan"]) == (ref.mode, ref.plan))
            and r[key] is not None
        ]
        ref.smallest_error = min(measured) if measured else float("nan")
    header = {
        "scene": str(config.path.name),
        "scene_hash": s_hash,
        "size": [cam.width, cam.height],
        "quick": quick,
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
    result.tables = tables(points, truth is not None)
    if tangents:
        result.tangents = tangent_costs(repeat=1 if quick else 3)
    return result


def _measure(s: Series, spp, renders, own: Reference, truth, pixels, flip):
    """One sweep point: a row per seed and the point's summary over the seeds."""
    images = [im for im, _ in renders]
    rows = []
    for k, (image, t) in enumerate(renders):
        mse = metrics.mse(image, own.image)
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
            "mse": mse,
            "rmse": math.sqrt(mse),
            "relmse": metrics.relmse(image, own.image),
            "flip": metrics.flip_hdr(image, own.image, own.flip_parameters) if flip else None,
            "efficiency": 1.0 / (t.wall * mse) if t.wall * mse > 0 else None,
        }
        for key in ("truth_mse", "truth_rmse", "truth_relmse", "truth_flip"):
            row[key] = None
        if truth is not None:
            tm = metrics.mse(image, truth.image)
            row["truth_mse"], row["truth_rmse"] = tm, math.sqrt(tm)
            row["truth_relmse"] = metrics.relmse(image, truth.image)
            if flip:
                row["truth_flip"] = metrics.flip_hdr(image, truth.image, truth.flip_parameters)
        rows.append(row)
    variance = metrics.seed_variance(images)
    point = {
        "mode": s.mode,
        "plan": s.plan,
        "spp": spp,
        "seeds": len(rows),
        "variance": variance,
        "kernels_compiled": sum(r["kernels_compiled"] for r in rows),
    }
    for key in ("seconds", "tracing_s", "compile_s", "execution_s", "samples_per_s"):
        point[key] = float(np.mean([r[key] for r in rows]))
    for prefix, ref in (("", own), ("truth_", truth)):
        if ref is None:
            for key in ("mse", "rmse", "rmse_std", "relmse", "flip", "bias", "efficiency"):
                point[prefix + key] = None
            continue
        values = np.array([r[prefix + "mse"] for r in rows])
        rm = np.sqrt(values)
        point[prefix + "mse"] = float(values.mean())
        point[prefix + "rmse"] = float(rm.mean())
        point[prefix + "rmse_std"] = float(rm.std(ddof=1))
        point[prefix + "relmse"] = float(np.mean([r[prefix + "relmse"] for r in rows]))
        flips = [r[prefix + "flip"] for r in rows if r[prefix + "flip"] is not None]
        point[prefix + "flip"] = float(np.mean(flips)) if flips else None
        point[prefix + "bias"] = metrics.bias(values.mean(), variance, ref.rmse**2)
        point[prefix + "efficiency"] = 1.0 / (point["seconds"] * values.mean())
    for r in rows:
        r["bias"], r["variance"] = point["bias"], variance
        r["truth_bias"] = point["truth_bias"]
    return point, rows


# --------------------------------------------------------------------------- tables


def _curves(points, key):
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for p in points:
        if p.get(key) is None:
            continue
        label = f"{p['mode']}/{p['plan']}"
        xs, ys = out.get(label, ([], []))
        out[label] = ([*xs, p["seconds"]], [*ys, p[key]])
    return {k: (np.array(x), np.array(y)) for k, (x, y) in out.items()}


def _floors(points, key) -> dict[str, float]:
    """Each series' bias at its highest spp: the floor its error cannot go under, where it
    is at least BIAS_SIGNIFICANT of the RMSE there. A smaller bias estimate is not told
    apart from the estimate's own noise (pure noise measured under 0.4 x RMSE with 8 seeds,
    tests/test_bench.py) and is taken as 0."""
    bias_key = key.replace("rmse", "bias")
    out = {}
    for p in points:  # in spp order: the last one per series stays
        if p.get(bias_key) is not None:
            significant = p[bias_key] >= BIAS_SIGNIFICANT * p[key]
            out[f"{p['mode']}/{p['plan']}"] = p[bias_key] if significant else 0.0
    return out


def error_at(x, y, bias_floor, seconds) -> tuple[float | None, str]:
    """A curve's error at `seconds`: log-log interpolation where measured, extrapolated
    past its last point by MSE = bias^2 + c / seconds ("~"), None before its first."""
    order = np.argsort(x)
    x, y = x[order], y[order]
    if seconds < x[0]:
        return None, "-"
    if seconds <= x[-1]:
        ly = np.interp(math.log(seconds), np.log(x), np.log(np.maximum(y, 1e-30)))
        return float(math.exp(ly)), ""
    floor = bias_floor or 0.0
    c = max(y[-1] ** 2 - floor**2, 0.0) * x[-1]
    return float(math.sqrt(floor**2 + c / seconds)), "~"


def equal_time(points, key="rmse", n=4) -> dict:
    """Each series' error at common seconds, from the latest first point of any series
    (where every one has been measured) to the largest seconds measured."""
    curves = _curves(points, key)
    if not curves:
        return {"seconds": [], "errors": {}}
    lo = max(float(x.min()) for x, _ in curves.values())
    hi = max(float(x.max()) for x, _ in curves.values())
    grid = np.geomspace(lo, hi, n) if hi > lo else np.array([lo])
    floors = _floors(points, key)
    errors = {
        label: [error_at(x, y, floors.get(label), float(t)) for t in grid]
        for label, (x, y) in curves.items()
    }
    return {"seconds": [float(t) for t in grid], "errors": errors}


def seconds_to_reach(x, y, bias_floor, target) -> tuple[float | None, str]:
    """Seconds for a curve (seconds x, error y) to reach `target`: interpolated in log-log
    where measured, else extrapolated by MSE = bias^2 + c / seconds from its last point
    ("~"), or never where the bias floor is at or above the target."""
    order = np.argsort(x)
    x, y = x[order], y[order]
    below = np.nonzero(y <= target)[0]
    if below.size:
        k = int(below[0])
        if k == 0:
            return float(x[0]), "<="
        lx, ly = np.log(x[k - 1 : k + 1]), np.log(y[k - 1 : k + 1])
        frac = (math.log(target) - ly[0]) / (ly[1] - ly[0]) if ly[1] != ly[0] else 1.0
        return float(math.exp(lx[0] + frac * (lx[1] - lx[0]))), ""
    floor = bias_floor or 0.0
    if floor >= target:
        return None, "never"
    c = max(y[-1] ** 2 - floor**2, 1e-30) * x[-1]
    return float(c / (target**2 - floor**2)), "~"


def equal_error(points, key="rmse", targets=None) -> dict:
    curves = _curves(points, key)
    if not curves:
        return {"targets": [], "seconds": {}}
    floors = _floors(points, key)
    if targets is None:
        smallest = sorted(float(y.min()) for _, y in curves.values())
        lo, hi = smallest[0] / 2, smallest[-1]
        targets = [float(t) for t in np.geomspace(hi, lo, 3)] if hi > lo else [lo]
    out = {}
    for label, (x, y) in curves.items():
        out[label] = [seconds_to_reach(x, y, floors.get(label), t) for t in targets]
    return {"targets": targets, "seconds": out}


def tables(points, with_truth: bool) -> dict:
    out = {"equal_time": equal_time(points), "equal_error": equal_error(points)}
    if with_truth:
        out["equal_time_truth"] = equal_time(points, "truth_rmse")
        out["equal_error_truth"] = equal_error(points, "truth_rmse")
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
    "backend_s", "execution_s", "kernels", "kernels_compiled", "samples_per_s", "mse", "rmse",
    "relmse", "flip", "bias", "variance", "efficiency", "truth_mse", "truth_rmse",
    "truth_relmse", "truth_flip", "truth_bias",
)  # fmt: skip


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
    }
    return json.dumps(_clean(data), indent=1)


def write_plot(path, result: BenchResult) -> None:
    """Error against seconds, log-log: noise-only (against the mode's own reference)
    dashed, against the truth solid; error bars: the spread over the seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=100)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    labels = list(dict.fromkeys((p["mode"], p["plan"]) for p in result.points))
    mode_names = list(dict.fromkeys(m for m, _ in labels))
    for mode, plan in labels:  # a colour per mode, a marker per plan
        pts = [p for p in result.points if (p["mode"], p["plan"]) == (mode, plan)]
        x = [p["seconds"] for p in pts]
        color = colors[mode_names.index(mode) % len(colors)]
        marker = "o" if plan == "auto" else "s"
        for prefix, style, name in (("", "--", "noise"), ("truth_", "-", "vs truth")):
            if pts[0].get(prefix + "rmse") is None:
                continue
            y = [p[prefix + "rmse"] for p in pts]
            err = [p[prefix + "rmse_std"] for p in pts]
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
    objects = prepare_objects(bench_config(config, quick))
    return run_bench(config, modes, tuple(plans), quick, seeds, references, objects=objects)
