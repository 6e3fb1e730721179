"""The renderer-free asset checks on a production-sized part: benchmarks/bench_assets.py's
displaced UV sphere (2 * rings * segments triangles, u mirrored) with a 4096^2 map.

Run: `/usr/bin/time -v .venv/bin/python benchmarks/bench_asset_checks.py [--rings 500]
[--segments 1000] [--texture 4096]` (peak RSS from time -v).

The part carries TANGENT (Lengyel's per-vertex tangents, `compute_tangents(method="vertex")`,
made here and not timed), so every check runs; MikkTSpace from the file's data, which the
`mikktspace` check compares with, is timed on its own line, since the compiled MikkTSpace
replaces it. The map is the bench's 16-bit normal map formula (a sum of functions
of u alone and v alone, so green's ratio is 1: undecided), as float32 stored values.
Prints seconds per stage; figures on a shared machine are noisy (quote the load average).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from bench_assets import displaced_sphere

from nmcompare.checks.asset import CHECKS, CheckPart
from nmcompare.core.tangents import compute_tangents


def normal_map(n: int) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    tilt = 0.3 * np.stack([np.sin(60 * x), np.cos(45 * y)], -1)
    nz = np.sqrt(1.0 - (tilt**2).sum(-1, keepdims=True))
    stored = np.concatenate([tilt, nz], -1) * 0.5 + 0.5
    return (np.round(stored * 65535) / 65535).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rings", type=int, default=500)
    parser.add_argument("--segments", type=int, default=1000)
    parser.add_argument("--texture", type=int, default=4096)
    args = parser.parse_args()
    t = time.perf_counter()
    positions, normals, uvs, faces = displaced_sphere(args.rings, args.segments)
    stored = normal_map(args.texture)
    print(f"asset: {len(faces)} triangles, {args.texture}^2 map ({time.perf_counter() - t:.1f} s)")
    t = time.perf_counter()
    corner = compute_tangents(positions, normals, uvs, faces, method="vertex").reshape(-1, 4)
    tangents = np.zeros((len(positions), 4))
    tangents[faces.ravel()] = corner  # per vertex: every corner of a vertex agrees
    print(f"TANGENT for the file (per vertex, not a check): {time.perf_counter() - t:.1f} s")
    part = CheckPart("sphere", positions, normals, uvs, faces, tangents=tangents,
                     normal_map=stored, map_name="normal.png")  # fmt: skip
    stages = {}

    def timed(name, work):
        t, c = time.perf_counter(), time.process_time()
        out = work()
        stages[name] = (time.perf_counter() - t, time.process_time() - c)
        return out

    g = part.geometry
    timed("islands (validate.uv_islands)", lambda: g.islands)
    timed("face terms, corner normals and TANGENT", lambda: (g.terms, g.corner_normals, g.supplied))
    timed("texel raster (OpenGL)", lambda: g.texel_islands)
    mikk = "MikkTSpace from the file (compute_tangents)"
    timed(mikk, lambda: g.mikktspace)
    for name, check in CHECKS.items():
        result = timed(name, lambda check=check: check(part))
        fig = "-" if result.figure is None else f"{result.figure:.3g}"
        print(f"  {name}: {result.status}, {fig} {result.unit}")
    # CPU seconds (all threads) beside wall seconds: on a shared machine the wall clock
    # waits for other processes; numpy here is single-threaded, llvmpipe is not.
    print(f"{'stage':45s} {'wall s':>7s} {'cpu s':>7s}")
    for k, (wall, cpu) in stages.items():
        print(f"{k:45s} {wall:7.2f} {cpu:7.2f}")
    own = [sum(v[i] for k, v in stages.items() if k != mikk) for i in (0, 1)]
    print(f"{'checks, without compute_tangents':45s} {own[0]:7.2f} {own[1]:7.2f}")
    print(f"load average: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
