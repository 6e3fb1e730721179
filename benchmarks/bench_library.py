"""Assets per minute for `nmcompare validate DIR`: serial, --jobs 2, and a Dask LocalCluster.

Run: `.venv/bin/python benchmarks/bench_library.py [--assets 12] [--views 6] [--size 64]
[--workers 2] [--repeat 3]`.

Writes a folder of generated glTF boxes (tests/asset_files.py: half of them with mirrored
faces, 2 to 4 cells per face side, .gltf and .glb alternating) and validates it with
`library.validate_library` three ways: one worker process at a time (`--jobs 1`), `--workers`
at a time (`--jobs 2`), and on a Dask LocalCluster of `--workers` single-threaded worker
processes (started before the clock; its start-up is printed on its own). Every asset runs
in its own fresh interpreter in each backend, so the start of Python, Mitsuba and the JIT
(kernels from Dr.Jit's disk cache) is part of each asset's cost. The rows of the three runs
must be identical (seconds aside). Figures on a shared machine are noisy: quote the machine's
load with them.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from asset_files import write_box  # noqa: E402

from nmcompare.assets import library  # noqa: E402
from nmcompare.assets.asset import AssetOptions  # noqa: E402


def make_assets(folder: Path, count: int) -> None:
    for k in range(count):
        mirrored = (0, 2, 4) if k % 2 else ()
        suffix = ".glb" if k % 4 < 2 else ".gltf"
        write_box(folder / f"box{k:02d}{suffix}", mirrored=mirrored, cells=2 + k % 3)


def plain(rows):
    return [{k: v for k, v in row.items() if k != "seconds"} for row in rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", type=int, default=12)
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=3, help="runs per backend; best kept")
    args = parser.parse_args()
    options = AssetOptions(views=args.views, size=args.size)
    print(
        f"{args.assets} generated boxes, {args.views} views of {args.size}x{args.size} each; "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start"
    )
    with tempfile.TemporaryDirectory(prefix="bench-library-") as tmp:
        folder = Path(tmp) / "assets"
        folder.mkdir()
        make_assets(folder, args.assets)
        library.validate_library([folder], Path(tmp) / "warm", options, jobs=1)  # JIT cache
        from distributed import Client, LocalCluster

        start = time.perf_counter()
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, dashboard_address=None)
        client = Client(cluster)
        print(f"Dask LocalCluster of {args.workers} started in "
              f"{time.perf_counter() - start:.2f} s (not counted below)")  # fmt: skip
        backends = {
            "serial (--jobs 1)": {"jobs": 1},
            f"--jobs {args.workers}": {"jobs": args.workers},
            f"Dask LocalCluster ({args.workers})": {"backend": client},
        }
        best = dict.fromkeys(backends, float("inf"))
        inside = dict.fromkeys(backends, 0.0)
        reference = None
        for r in range(args.repeat):  # interleaved, so a change in load hits every backend
            for name, kwargs in backends.items():
                out = Path(tmp) / f"run{r}-{len(name)}"
                start = time.perf_counter()
                rows = library.validate_library([folder], out, options, **kwargs)
                seconds = time.perf_counter() - start
                reference = reference or plain(rows)
                assert plain(rows) == reference, f"{name}: rows differ from the serial run"
                if seconds < best[name]:
                    best[name], inside[name] = seconds, sum(row["seconds"] for row in rows)
        client.close()
        cluster.close()
        serial = best["serial (--jobs 1)"]
        print(f"best of {args.repeat}; load average {os.getloadavg()[0]:.1f} at the end")
        for name, seconds in best.items():
            print(
                f"  {name:<22} {seconds:7.2f} s  {60 * args.assets / seconds:6.1f} assets/min  "
                f"speed-up {serial / seconds:4.2f}x  (validation inside the workers: "
                f"{inside[name]:.1f} s)"
            )
        verdicts = [row["verdict"] for row in reference]
        print(f"verdicts: {verdicts.count('agrees')} agree, {verdicts.count('disagrees')} disagree")


if __name__ == "__main__":
    main()
