"""Render time per shading mode, warm, at one resolution and spp (a benchmark, not a test).

Prints the median of N warm renders for `flat`, `mitsuba` and `tbn` (and `no_tangent`),
and the ratios tbn/mitsuba and mitsuba/flat. The first render of each mode, which
compiles its kernels (or loads them from Dr.Jit's cache), is timed separately and left
out. Warm renders go round robin over the modes, so a machine whose speed drifts
affects every mode alike.

    .venv/bin/python benchmarks/bench_modes.py [SCENE] [--spp 64] [--repeats 9]
    (SCENE: default the packaged cube.yaml)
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

from nmcompare.core.backend import load_mitsuba  # noqa: E402
from nmcompare.scene.build import build_scene  # noqa: E402
from nmcompare.scene.config import load_config  # noqa: E402
from nmcompare.scene.prepare import prepare_objects  # noqa: E402

LIMITS = {"tbn/mitsuba": 1.10, "mitsuba/flat": 1.15}


def make_timer(mi, config, objects, mode, spp):
    """A function that renders `mode` once and returns the seconds it took."""
    import drjit as dr

    scene, _ = build_scene(mi, config, objects, mode)
    seed = config.scene.render.seed

    def once():
        start = time.perf_counter()
        image = mi.render(scene, spp=spp, seed=seed)
        dr.eval(image)
        dr.sync_thread()
        return time.perf_counter() - start

    return once


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "config", nargs="?", default=str(REPO / "nmcompare" / "data" / "scenes" / "cube.yaml")
    )
    parser.add_argument("--spp", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=9)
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
    modes = args.modes.split(",")
    timers = {mode: make_timer(mi, config, objects, mode, spp) for mode in modes}
    first = {mode: timer() for mode, timer in timers.items()}  # compiles (or loads) kernels
    warm = {mode: [] for mode in modes}
    for _ in range(args.repeats):  # round robin, so drift on a shared machine hits all modes
        for mode, timer in timers.items():
            warm[mode].append(timer())
    medians = {mode: statistics.median(times) for mode, times in warm.items()}
    print(f"{'mode':<11} {'first (s)':>10} {'median (s)':>11} {'min (s)':>8} {'max (s)':>8}")
    for mode in modes:
        times = warm[mode]
        print(
            f"{mode:<11} {first[mode]:10.3f} {medians[mode]:11.3f} {min(times):8.3f} "
            f"{max(times):8.3f}"
        )
    failed = False
    for ratio, limit in LIMITS.items():
        a, b = ratio.split("/")
        if a in medians and b in medians:
            value = medians[a] / medians[b]
            ok = value <= limit
            failed |= not ok
            print(f"{ratio:<13} {value:6.3f}  (limit {limit:.2f}: {'ok' if ok else 'OVER'})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
