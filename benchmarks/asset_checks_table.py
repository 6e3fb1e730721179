"""Run the asset checks on every mesh file given (or found under given folders) and print one
line per (model, part, check): status, figure, and the worst rows' figures.

Run: `.venv/bin/python benchmarks/asset_checks_table.py FILE_OR_DIR... [--rows N] [--json OUT]`.
Files nmcompare refuses are listed with their one-sentence reason.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from nmcompare.asset_checks import check_asset
from nmcompare.errors import UserError

SUFFIXES = (".gltf", ".glb", ".obj")


def files(args):
    for a in args:
        p = Path(a)
        if p.is_dir():
            yield from sorted(q for q in p.rglob("*") if q.suffix.lower() in SUFFIXES)
        else:
            yield p


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("paths", nargs="+")
    parser.add_argument("--rows", type=int, default=0, help="worst rows shown per check")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    out = {}
    for path in files(args.paths):
        start = time.perf_counter()
        try:
            checks = check_asset(path)
        except UserError as err:
            print(f"{path}: refused: {err}")
            continue
        wall = time.perf_counter() - start
        out[str(path)] = checks.to_json()
        print(f"== {path}: {checks.status} ({wall:.1f} s)")
        for r in checks.results:
            fig = "-" if r.figure is None else f"{r.figure:.4g}"
            print(f"  {r.part[:28]:28s} {r.name:11s} {r.status:15s} {fig:>9s} {r.unit:9s} {r.message}")
            if r.fix and r.status != "info":
                print(f"      fix: {r.fix}")
            shown = sorted(
                (row for row in r.rows if row.figure is not None),
                key=lambda row: -row.figure if r.name != "green" else row.figure,
            )[: args.rows]
            for row in shown:
                where = row.pair if row.pair is not None else row.island
                vals = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.values.items()}
                print(f"      {where}: {row.status} {row.figure:.4g} {vals}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
