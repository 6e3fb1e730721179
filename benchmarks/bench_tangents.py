"""Time each tangent method on a ~100k-triangle UV sphere with a mirrored half.

Run: `.venv/bin/python benchmarks/bench_tangents.py [--rings 200] [--segments 250] [--repeat 5]`.
Prints the median wall time of each method in seconds. The limit to meet is mikktspace
<= 1.0 s for 100k triangles on a 2-core machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

from nmcompare.core.meshes import mirrored_uv_sphere
from nmcompare.core.tangents import METHODS, compute_tangents


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rings", type=int, default=200)
    parser.add_argument("--segments", type=int, default=250)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    pos, nrm, uv, faces = mirrored_uv_sphere(args.rings, args.segments)
    print(f"mesh: {len(pos)} vertices, {len(faces)} triangles, median of {args.repeat} runs")
    print(f"{'method':<12}{'seconds':>10}")
    for method in METHODS:
        compute_tangents(pos, nrm, uv, faces, method)  # warm-up
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            compute_tangents(pos, nrm, uv, faces, method)
            times.append(time.perf_counter() - t0)
        print(f"{method:<12}{statistics.median(times):>10.3f}")


if __name__ == "__main__":
    main()
