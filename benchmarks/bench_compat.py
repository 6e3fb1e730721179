"""Renderer compatibility on a production-sized asset: ~1M triangles and a 4k normal map.

Run: `.venv/bin/python benchmarks/bench_compat.py [--rings 500] [--segments 1000]
[--texture 4096] [--max-samples N] [--keep DIR]`; for the peak RSS of the whole process run
it under `/usr/bin/time -v`.

Writes `bench_assets`' asset (a displaced UV sphere whose halves are mirrored, 4k albedo and
16-bit normal map, MikkTSpace tangents) in a temporary folder, prepares it as `validate`
does, then runs `compat.check_compat` with every renderer: texture-space samples from the
OpenGL UV raster, Mitsuba's two modes through its surface interaction, the engine frames in
numpy. Prints samples, strides, each stage's seconds and this process's peak RSS, with the
load average (the machine is shared: figures are noisy).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_assets import displaced_sphere, write_ply, write_scene, write_textures

import nmcompare  # noqa: F401  (sets up LLVM before drjit)


def main() -> None:
    from nmcompare.checks.compat import MAX_SAMPLES, check_compat
    from nmcompare.scene.config import load_config
    from nmcompare.scene.prepare import prepare_objects

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rings", type=int, default=500)
    parser.add_argument("--segments", type=int, default=1000)
    parser.add_argument("--texture", type=int, default=4096)
    parser.add_argument("--max-samples", type=int, default=MAX_SAMPLES)
    parser.add_argument("--keep", type=Path, help="write the assets here and keep them")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        write_ply(folder / "mesh.ply", *displaced_sphere(args.rings, args.segments))
        write_textures(folder, args.texture)
        config = load_config(write_scene(folder))
        t = time.perf_counter()
        objects = prepare_objects(config)
        prepare = time.perf_counter() - t
        print(
            f"asset: {len(objects[0].mesh.faces)} triangles, {args.texture}^2 maps; "
            f"prepared in {prepare:.1f} s (load average {os.getloadavg()[0]:.2f})"
        )
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        report = check_compat(config, objects, max_samples=args.max_samples)
    for part in report.parts:
        print(
            f"part {part.part}: {part.samples} samples ({part.centroid_samples} at centroids), "
            f"{part.islands} islands, strides {part.strides}, "
            f"triangles sampled {part.triangles_sampled}/{part.triangles}"
        )
    print(
        f"check_compat: {report.seconds:.1f} s: "
        + ", ".join(f"{k} {v:.2f} s" for k, v in report.timings.items())
    )
    for name, r in report.renderers.items():
        worst = r.worst
        print(
            f"  {name:20s} worst island p99 {worst.p99:8.3f} deg "
            f"({'mirrored' if worst.mirrored else 'plain'}), visibly off: {r.visibly_off}"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(
        f"peak RSS of this process {peak:.2f} GiB, {before:.2f} GiB before check_compat "
        f"(writing and preparing the asset) (load average {os.getloadavg()[0]:.2f})"
    )


if __name__ == "__main__":
    main()
