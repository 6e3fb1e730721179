"""Time each tangent method on a ~100k-triangle UV sphere with a mirrored half.

Run: `.venv/bin/python benchmarks/bench_tangents.py [--rings 200] [--segments 250] [--repeat 5]`.
Prints the median wall time of each method in seconds. The floor to meet is mikktspace
<= 1.0 s for 100k triangles on a 2-core machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from nmcompare.tangents import METHODS, compute_tangents


def mirrored_uv_sphere(rings: int, segments: int):
    """Sphere whose u runs 0 -> 1 -> 0 around the equator: the two halves mirror in u.

    The seam column at longitude 0 is duplicated (u = 0 and u = 1 would differ), the
    mirror line at longitude pi is shared (both halves have u = 1 there), as an artist's
    mirrored UV layout would be.
    """
    theta = np.linspace(0.0, np.pi, rings + 1)  # polar angle, v = 1 - theta / pi
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)  # last column duplicates the first
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    pos = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    pos = pos.reshape(-1, 3)
    u = 1.0 - np.abs(ph / np.pi - 1.0)  # 0 at phi = 0, 1 at phi = pi, 0 at phi = 2 pi
    uv = np.stack([u, 1.0 - th / np.pi], -1).reshape(-1, 2)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return pos, pos.copy(), uv, faces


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
