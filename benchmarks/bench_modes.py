"""Render time per shading mode, warm, at one resolution and spp (a benchmark, not a test).

Prints the median of N warm renders for `flat`, `mitsuba` and `tbn` (and `no_tangent`),
and the ratios tbn/mitsuba and mitsuba/flat. The first render of each mode, which
compiles its kernels, is timed separately and left out of the median.

    .venv/bin/python benchmarks/bench_modes.py [scenes/cube.yaml] [--spp 64] [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from nmcompare.backend import load_mitsuba  # noqa: E402
from nmcompare.config import load_config  # noqa: E402
from nmcompare.scene import build_scene, prepare_objects  # noqa: E402

FLOORS = {"tbn/mitsuba": 1.10, "mitsuba/flat": 1.15}


def time_mode(mi, config, objects, mode, spp, repeats):
    import drjit as dr

    scene, _ = build_scene(mi, config, objects, mode)
    seed = config.scene.render.seed

    def once():
        start = time.perf_counter()
        image = mi.render(scene, spp=spp, seed=seed)
        dr.eval(image)
        dr.sync_thread()
        return time.perf_counter() - start

    first = once()
    return first, [once() for _ in range(repeats)]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default=str(REPO / "scenes" / "cube.yaml"))
    parser.add_argument("--spp", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--modes", default="flat,no_tangent,mitsuba,tbn")
    args = parser.parse_args(argv)
    config = load_config(args.config)
    mi = load_mitsuba(config.scene.render.variant)
    import drjit as dr

    objects = prepare_objects(config)
    spp = args.spp or config.scene.render.spp
    cam = config.scene.camera
    print(
        f"{config.path.name}: {cam.width}x{cam.height}, {spp} spp, {args.repeats} warm renders "
        f"per mode; {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{dr.thread_count()} Dr.Jit threads, mitsuba {mi.__version__}"
    )
    medians = {}
    print(f"{'mode':<11} {'first (s)':>10} {'median (s)':>11} {'min (s)':>8} {'max (s)':>8}")
    for mode in args.modes.split(","):
        first, warm = time_mode(mi, config, objects, mode, spp, args.repeats)
        medians[mode] = statistics.median(warm)
        print(f"{mode:<11} {first:10.3f} {medians[mode]:11.3f} {min(warm):8.3f} {max(warm):8.3f}")
    failed = False
    for ratio, floor in FLOORS.items():
        a, b = ratio.split("/")
        if a in medians and b in medians:
            value = medians[a] / medians[b]
            ok = value <= floor
            failed |= not ok
            print(f"{ratio:<13} {value:6.3f}  (floor {floor:.2f}: {'ok' if ok else 'OVER'})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
