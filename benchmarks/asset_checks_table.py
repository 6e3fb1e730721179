"""Run the asset checks on every mesh file given (or found under given folders) and print one
line per (model, part, check): status, figure, message; with `--broken`, also on copies of
each file broken in memory, one defect at a time, with the checks that should catch it.

Run: `.venv/bin/python benchmarks/asset_checks_table.py FILE_OR_DIR... [--broken]
[--rows N] [--json OUT]`. Files nmcompare refuses are listed with their one-sentence reason.

Broken copies (the same defects as tests/test_asset_checks.py's, on real files):
  w negated         every TANGENT w times -1                       -> handedness
  T rotated 90      every TANGENT turned 90 degrees about its normal -> tangent
  green inverted    the map's green channel g -> 1 - g             -> green
  sRGB encoded      the map's values through linear-to-sRGB         -> encoding
  island tilted     the texels of the island with the longest compared seam (and the free
                    texels within 2 of them, its padding) re-baked with the frame tilted
                    30 degrees about T                              -> seams
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from nmcompare.checks.asset import CHECKS, load_parts, run_checks
from nmcompare.core.conventions import linear_to_srgb
from nmcompare.core.errors import UserError

SUFFIXES = (".gltf", ".glb", ".obj")


def files(args):
    for a in args:
        p = Path(a)
        if p.is_dir():
            yield from sorted(q for q in p.rglob("*") if q.suffix.lower() in SUFFIXES)
        else:
            yield p


def _w_negated(part):
    if part.tangents is None:
        return None
    t = np.array(part.tangents)
    t[:, 3] *= -1
    return dataclasses.replace(part, tangents=t)


def _rotated(part):
    if part.tangents is None:
        return None
    t = np.array(part.tangents)
    n = np.asarray(part.normals)
    t[:, :3] = np.cross(n, t[:, :3])
    return dataclasses.replace(part, tangents=t)


def _map(part, change):
    if part.normal_map is None:
        return None
    return dataclasses.replace(part, normal_map=change(part.normal_map.copy()))


def _green(m):
    m[..., 1] = 1.0 - m[..., 1]
    return m


TILT_DEG = 30.0


def _tilted_island(part):
    """Re-bake the island with the longest compared seam: its texels' tangent-space normal
    turned `TILT_DEG` about x (the frame tilted about T)."""
    from nmcompare.checks.asset import seams

    if part.normal_map is None:
        return None
    rows = [r for r in seams.check(part).rows if r.figure is not None and r.pair[0] != r.pair[1]]
    if not rows:
        return None
    island = max(rows, key=lambda r: r.values["texels"]).pair[1]
    from scipy.ndimage import binary_dilation

    labels = part.geometry.texel_islands
    m = part.normal_map.copy()
    # the island's texels and the uncovered ones within 2 texels: a baker's padding
    sel = labels == island
    sel |= binary_dilation(sel, iterations=2) & (labels < 0)
    d = m[sel].astype(np.float64) * 2 - 1
    a = np.radians(TILT_DEG)
    y, z = d[:, 1] * np.cos(a) - d[:, 2] * np.sin(a), d[:, 1] * np.sin(a) + d[:, 2] * np.cos(a)
    d[:, 1], d[:, 2] = y, z
    m[sel] = (np.clip(d * 0.5 + 0.5, 0, 1)).astype(np.float32)
    return dataclasses.replace(part, normal_map=m), island


BROKEN = {
    "w negated": (_w_negated, "handedness"),
    "T rotated 90": (_rotated, "tangent"),
    "green inverted": (lambda p: _map(p, _green), "green"),
    "sRGB encoded": (
        lambda p: _map(p, lambda m: linear_to_srgb(m).astype(np.float32)),
        "encoding",
    ),
    "island tilted": (_tilted_island, "seams"),
}


def show(model, results, rows):
    for r in results:
        fig = "-" if r.figure is None else f"{r.figure:.4g}"
        print(f"  {model[:24]:24s} {r.part[:26]:26s} {r.name:11s} {r.status:15s} {fig:>9s} "
              f"{r.unit:10s} {r.message}")  # fmt: skip
        if r.fix and r.status == "fail":
            print(f"      fix: {r.fix}")
        shown = sorted((x for x in r.rows if x.figure is not None), key=lambda x: -x.figure)
        for row in shown[:rows]:
            where = row.pair if row.pair is not None else row.island
            print(f"      {where}: {row.status} {row.figure:.4g}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("paths", nargs="+")
    parser.add_argument("--rows", type=int, default=0, help="worst rows shown per check")
    parser.add_argument("--broken", action="store_true")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    out = {}
    for path in files(args.paths):
        start = time.perf_counter()
        try:
            parts = load_parts(path)
        except UserError as err:
            print(f"{path}: refused: {err}")
            continue
        results = [r for part in parts for r in run_checks(part)]
        status = sorted({r.status for r in results})
        print(f"== {path} ({time.perf_counter() - start:.1f} s): {', '.join(status)}")
        show(path.stem, results, args.rows)
        out[str(path)] = [r.to_json() for r in results]
        if not args.broken:
            continue
        for name, (make, check) in BROKEN.items():
            for part in parts:
                made = make(part)
                if made is None:
                    continue
                extra = ""
                if isinstance(made, tuple):
                    made, island = made
                    extra = f" (island {island})"
                r = CHECKS[check](made)
                fig = "-" if r.figure is None else f"{r.figure:.4g}"
                label = f"{path.stem} / {name}{extra}"
                print(f"  {label:40s} {part.label[:26]:26s} {check:11s} {r.status:9s} {fig}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
