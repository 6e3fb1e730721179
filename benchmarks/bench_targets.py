"""The performance targets in one table: each measured ratio against its limit.

Run: `make bench`, or `.venv/bin/python benchmarks/bench_targets.py [--c-source
PATH/mikktspace.c] [--repeats 3] [--quick]`. The C file (mmikk/MikkTSpace, not shipped
with nmcompare) may also come from the environment variable MIKKTSPACE_C; without it the
two ratios against it say "not measured".

Rows, each measured here (subprocesses for the CLI, so start-up counts where a user
pays it; in-process otherwise), medians of --repeats runs after one warm-up run each
(Dr.Jit's kernel cache warm), taken round robin where two things are compared:

- **asset, all modes / flat**: `nmcompare render` of the 1M-triangle asset of
  benchmarks/bench_assets.py (a displaced UV sphere with a mirrored half, 4k albedo and
  normal map, 256x256, 4 spp) with every default mode, over the same with `--modes flat`;
- **asset, 1M / 100k**: the same render (every mode) of the 1M asset over the 100k one
  (same textures); at most linear (10x) and at most 11x;
- **asset flat render / mikktspace.c**: the 1M asset's `--modes flat` render over the time
  of mikktspace.c (gcc -O2, benchmarks/bench_tangents.py's driver) on the asset's own mesh;
- **MikkTSpace / mikktspace.c** at 1M triangles and **MikkTSpace growth** 100k -> 1M: the
  compiled MikkTSpace (`compute_tangents`) on bench_tangents.py's mirrored UV spheres;
- **cube CLI / its renders**: the wall time of `nmcompare render cube` over the sum of the
  render seconds its EXR records; **import nmcompare.cli**: seconds of that import in a
  fresh interpreter;
- **auto / camera-ray floor**: per mode, the effect plan `auto` rendering scenes/cube.yaml
  (512x512, 64 spp, the job's one scene as `render` builds it) over a depth-only
  camera-ray pass (Mitsuba's `aov` integrator, `dd:depth`, the same sampler and spp);
  the worst mode is the row, every mode is printed below the table.

It prints the date, the machine and the load average before and after: a loaded machine
inflates wall times unevenly, so rerun on a quiet one before quoting a figure.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_assets  # noqa: E402
import bench_tangents  # noqa: E402

LIMITS = {
    "asset, all modes / flat": 1.5,
    "asset, 1M / 100k render": 11.0,
    "asset flat render / mikktspace.c": 4.0,
    "MikkTSpace / mikktspace.c, 1M": 1.3,
    "MikkTSpace growth, 100k -> 1M": 11.0,
    "cube CLI / its renders": 1.25,
    "import nmcompare.cli (s)": 0.15,
    "auto / camera-ray floor, worst mode": 1.3,
}
SIZES = {"100k": (158, 316), "1M": (500, 1000)}  # rings x segments: 2 * r * s triangles
SPHERES = {"100k": (200, 250), "1M": (632, 792)}  # bench_tangents.py's defaults


@dataclass
class Row:
    name: str
    value: float | None
    how: str

    def cells(self) -> list[str]:
        limit = LIMITS[self.name]
        if self.value is None:
            return [self.name, "not measured", f"<= {limit:g}", "-", self.how]
        verdict = "met" if self.value <= limit else "MISSED"
        return [self.name, f"{self.value:.3g}", f"<= {limit:g}", verdict, self.how]


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f}"


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "nmcompare", *map(str, args)]


def wall(command: list[str]) -> float:
    """Wall seconds of a subprocess that must succeed."""
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return seconds


def round_robin(calls: dict, repeats: int) -> dict[str, float]:
    """Median seconds per call after one warm-up each, the calls interleaved."""
    for call in calls.values():
        call()
    times = {key: [] for key in calls}
    for _ in range(repeats):
        for key, call in calls.items():
            times[key].append(call())
    return {key: statistics.median(v) for key, v in times.items()}


def write_asset(folder: Path, rings: int, segments: int, textures: Path | None):
    """bench_assets.py's asset: mesh.ply, albedo.png, normal.png (shared if given), scene."""
    folder.mkdir(parents=True, exist_ok=True)
    mesh = bench_assets.displaced_sphere(rings, segments)
    bench_assets.write_ply(folder / "mesh.ply", *mesh)
    if textures is None:
        bench_assets.write_textures(folder, 4096)
    else:
        for name in ("albedo.png", "normal.png"):  # a copy: references stay in the folder
            shutil.copyfile(textures / name, folder / name)
    return bench_assets.write_scene(folder), mesh


def asset_rows(tmp: Path, repeats: int, dll) -> list[Row]:
    scenes, meshes = {}, {}
    textures = None
    for name, (rings, segments) in SIZES.items():
        scenes[name], meshes[name] = write_asset(tmp / name, rings, segments, textures)
        textures = textures or tmp / name
    out = tmp / "out"
    calls = {
        (name, modes): lambda s=scene, m=modes: wall(
            cli("render", s, "--out", out, *(["--modes", "flat"] if m == "flat" else []))
        )
        for name, scene in scenes.items()
        for modes in ("flat", "all")
    }
    t = round_robin(calls, repeats)
    how = f"nmcompare render, 256x256, 4 spp, median of {repeats}"
    rows = [
        Row("asset, all modes / flat", t[("1M", "all")] / t[("1M", "flat")],
            f"{how}: {t[('1M', 'all')]:.2f} s / {t[('1M', 'flat')]:.2f} s"),
        Row("asset, 1M / 100k render", t[("1M", "all")] / t[("100k", "all")],
            f"every mode: {t[('1M', 'all')]:.2f} s / {t[('100k', 'all')]:.2f} s (linear: 10)"),
    ]  # fmt: skip
    c_time = None
    if dll is not None:
        pos, nrm, uv, faces = meshes["1M"]
        c_time = bench_tangents.median_time(
            bench_tangents.c_tangents(dll, pos, nrm, uv, faces), repeats
        )[0]
    rows.append(
        Row(
            "asset flat render / mikktspace.c",
            t[("1M", "flat")] / c_time if c_time else None,
            f"{t[('1M', 'flat')]:.2f} s / {c_time:.2f} s (C on the asset's mesh)"
            if c_time
            else "needs --c-source or MIKKTSPACE_C",
        )
    )
    return rows


def tangent_rows(repeats: int, dll) -> list[Row]:
    from nmcompare.core.meshes import mirrored_uv_sphere
    from nmcompare.core.tangents import compute_tangents

    ours, c = {}, {}
    for name, (rings, segments) in SPHERES.items():
        mesh = mirrored_uv_sphere(rings, segments)
        calls = {"ours": lambda m=mesh: compute_tangents(*m, "mikktspace")}
        if dll is not None:
            calls["c"] = bench_tangents.c_tangents(dll, *mesh)
        for key, fn in calls.items():
            fn()  # warm-up
            (ours if key == "ours" else c)[name] = bench_tangents.median_time(fn, repeats)[0]
    growth = ours["1M"] / ours["100k"]
    how = f"mirrored UV spheres, median of {repeats}"
    return [
        Row("MikkTSpace / mikktspace.c, 1M", ours["1M"] / c["1M"] if c else None,
            f"{how}: {ours['1M']:.3f} s / {c['1M']:.3f} s" if c else "needs the C file"),
        Row("MikkTSpace growth, 100k -> 1M", growth,
            f"{ours['1M']:.3f} s / {ours['100k']:.3f} s"
            + (f" (C: {c['1M'] / c['100k']:.2f}x)" if c else "")),
    ]  # fmt: skip


def exr_render_seconds(path: Path) -> float:
    from nmcompare.io.exr import read_layers

    _, meta = read_layers(path)
    return sum(float(v) for k, v in meta.items() if k.startswith("seconds."))


def cli_rows(tmp: Path, repeats: int) -> list[Row]:
    out = tmp / "cube"
    ratios = []
    wall(cli("render", "cube", "--out", out))  # warm-up
    for _ in range(repeats):
        seconds = wall(cli("render", "cube", "--out", out))
        ratios.append((seconds / exr_render_seconds(out / "cube.exr"), seconds))
    ratio, seconds = sorted(ratios)[len(ratios) // 2]
    code = (
        "import time; t = time.perf_counter(); import nmcompare.cli; print(time.perf_counter() - t)"
    )
    imports = []
    for _ in range(max(5, repeats)):
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        imports.append(float(done.stdout.strip().splitlines()[-1]))
    return [
        Row("cube CLI / its renders", ratio,
            f"nmcompare render cube: {seconds:.2f} s wall, median of {repeats}"),
        Row("import nmcompare.cli (s)", statistics.median(imports),
            f"fresh interpreter, median of {len(imports)}"),
    ]  # fmt: skip


def floor_ratios(repeats: int, size: int = 512, spp: int = 64) -> dict[str, tuple[float, float]]:
    """Per mode (auto seconds / floor seconds) in wall and process CPU seconds."""
    from nmcompare.core.backend import load_mitsuba
    from nmcompare.data import SCENES
    from nmcompare.rendering.plan import make_plan
    from nmcompare.scene.build import JobScene
    from nmcompare.scene.config import load_config
    from nmcompare.scene.prepare import prepare_objects

    config = load_config(SCENES / "cube.yaml")
    config.scene.camera.width = config.scene.camera.height = size
    config.scene.render.spp = spp
    objects = prepare_objects(config)
    modes = list(config.scene.modes)
    mi = load_mitsuba(config.scene.render.variant)
    import drjit as dr

    plan = make_plan(config, objects, modes, "auto", spp=spp)
    job = JobScene(mi, config, objects, plan)
    integrators = {"floor": mi.load_dict({"type": "aov", "aovs": "dd:depth"})}
    for mode in modes:
        job.use(mode)
        integrators[mode] = job.integrator(mode)
    cpu: dict[str, list[float]] = {}

    def render(key):
        def run():
            if key != "floor":
                job.use(key)
            start, c = time.perf_counter(), time.process_time()
            dr.eval(
                mi.render(
                    job.scene, spp=spp, seed=len(cpu.get(key, [])), integrator=integrators[key]
                )
            )
            dr.sync_thread()
            cpu.setdefault(key, []).append(time.process_time() - c)
            return time.perf_counter() - start

        return run

    t = round_robin({key: render(key) for key in integrators}, repeats)
    c = {key: statistics.median(v[1:]) for key, v in cpu.items()}
    return {m: (t[m] / t["floor"], c[m] / c["floor"]) for m in modes} | {
        "floor seconds": (t["floor"], c["floor"])
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--c-source", type=Path, default=os.environ.get("MIKKTSPACE_C") or None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="one run each (checks it works)")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    import nmcompare  # noqa: F401  (sets DRJIT_LIBLLVM_PATH before Dr.Jit loads)
    from nmcompare.core.provenance import machine

    info = machine()
    started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    before = load()
    print(
        f"{started}; {info['system']}, {info['cpu']}, {info['cores']} cores, "
        f"{info['drjit_threads']} Dr.Jit threads, Python {platform.python_version()}; "
        f"load average {before}"
    )
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        dll = None
        if args.c_source:
            if not Path(args.c_source).is_file():
                raise SystemExit(f"{args.c_source}: no such file (--c-source or MIKKTSPACE_C)")
            dll = bench_tangents.build_c(Path(args.c_source), tmp)
        rows += asset_rows(tmp, repeats, dll)
        rows += tangent_rows(max(repeats, 3), dll)
        rows += cli_rows(tmp, repeats)
    ratios = floor_ratios(max(repeats, 5))
    floor_wall, floor_cpu = ratios.pop("floor seconds")
    worst = max(ratios, key=lambda m: ratios[m][0])
    rows.append(
        Row("auto / camera-ray floor, worst mode", ratios[worst][0],
            f"{worst}; cube.yaml 512x512, 64 spp, floor {floor_wall:.3f} s (aov dd:depth)"),
    )  # fmt: skip
    header = ["target", "measured", "limit", "verdict", "how"]
    table = [header] + [r.cells() for r in rows]
    widths = [max(len(line[i]) for line in table) for i in range(len(header) - 1)]
    for i, line in enumerate(table):
        print(
            "  ".join(c.ljust(w) for c, w in zip(line[:-1], widths, strict=False)) + "  " + line[-1]
        )
        if i == 0:
            print("  ".join("-" * w for w in widths) + "  " + "-" * 3)
    print(
        "auto / floor per mode (wall; process CPU): "
        + ", ".join(f"{m} {w:.2f}; {c:.2f}" for m, (w, c) in ratios.items())
        + f"; floor {floor_wall:.3f} s wall, {floor_cpu:.3f} s CPU"
    )
    print(f"load average after: {load()} (before: {before})")
    return 0 if all(r.value is None or r.value <= LIMITS[r.name] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
