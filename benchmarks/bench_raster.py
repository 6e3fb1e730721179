"""The raster reference's cost next to one path-traced render (a benchmark, not a test).

Prints, in one run: OpenGL context creation, the first rasterization (shader compile),
the median of warm rasterizations, and one warm path-traced render of the same scene
(mode `tbn`) at the scene's spp, plus the median of the first-hit normal pass that
`validate` uses instead of a full render.

    .venv/bin/python benchmarks/bench_raster.py [SCENE] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from nmcompare.checks import raster  # noqa: E402
from nmcompare.checks.validate import raster_inputs  # noqa: E402
from nmcompare.core.backend import load_mitsuba  # noqa: E402
from nmcompare.rendering.renderer import mode_normals  # noqa: E402
from nmcompare.scene.build import build_scene  # noqa: E402
from nmcompare.scene.config import load_config  # noqa: E402
from nmcompare.scene.prepare import prepare_objects  # noqa: E402


def seconds(fn, repeats=1):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "config", nargs="?", default=str(REPO / "nmcompare" / "data" / "scenes" / "cube.yaml")
    )
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    config = load_config(args.config)
    objects = prepare_objects(config)
    cam = config.scene.camera
    mi = load_mitsuba(config.scene.render.variant)
    import drjit as dr

    inputs = raster_inputs(config, objects)
    context = seconds(raster.gl_context)[0]
    first = seconds(lambda: raster.rasterize(*inputs))[0]
    warm = seconds(lambda: raster.rasterize(*inputs), args.repeats)
    renderer = raster.gl_context()[0].info.get("GL_RENDERER", "")

    scene, _ = build_scene(mi, config, objects, "tbn")
    spp = config.scene.render.spp

    def trace():
        image = mi.render(scene, spp=spp, seed=0)
        dr.eval(image)
        dr.sync_thread()

    trace()  # compile
    traced = seconds(trace, args.repeats)
    mode_normals(config, objects, ["mitsuba", "tbn"])  # compile
    normals = seconds(lambda: mode_normals(config, objects, ["mitsuba", "tbn"]), args.repeats)

    print(f"{config.path.name}: {cam.width}x{cam.height}, {os.cpu_count()} cores {renderer}")
    print(
        f"raster: context {context * 1e3:.1f} ms, first {first * 1e3:.1f} ms, "
        f"warm median {statistics.median(warm) * 1e3:.1f} ms (of {args.repeats})"
    )
    print(f"path traced tbn, {spp} spp: warm median {statistics.median(traced):.3f} s")
    print(
        f"first-hit normals (mitsuba + tbn, for validate): "
        f"warm median {statistics.median(normals) * 1e3:.1f} ms"
    )
    print(f"path traced / raster: {statistics.median(traced) / statistics.median(warm):.0f}x")


if __name__ == "__main__":
    main()
