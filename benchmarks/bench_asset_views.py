"""`nmcompare validate model.glb` on a production-sized asset at the default 14 views.

Run: `.venv/bin/python benchmarks/bench_asset_views.py [--rings 500] [--segments 1000]
[--texture 4096] [--views 14] [--primitives 1] [--profile] [--keep DIR]`.

Writes a GLB of bench_assets.py's displaced UV sphere (2 * rings * segments triangles, a
mirrored half) whose material names a 4096^2 8-bit albedo PNG and a 16-bit normal-map PNG
(files beside it), split over `--primitives` glTF primitives of that one material, each
with its own vertices (as exporters write a model of many parts), then runs `nmcompare
validate model.glb --views N` as a subprocess and prints wall seconds and peak RSS
(os.wait4), each stage's seconds and what the pictures cost (seconds of the UV pictures
and of the picture views' renders, bytes on disk). `--profile` also runs the same
validation in-process under cProfile and prints where the time goes. Shared machine:
figures are noisy.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from bench_assets import displaced_sphere, run_measured, write_textures  # noqa: E402


def write_glb(path: Path, pos, normals, uv, faces, primitives: int = 1) -> None:
    blob, views, accessors = bytearray(), [], []

    def add(a: np.ndarray, kind: str, ctype: int) -> None:
        data = np.ascontiguousarray(a, np.float32 if ctype == 5126 else np.uint32).tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob.extend(data)
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": len(a), "type": kind}
        if kind == "VEC3" and ctype == 5126:
            acc.update(min=a.min(0).tolist(), max=a.max(0).tolist())
        accessors.append(acc)

    gl_uv = uv.copy()
    gl_uv[:, 1] = 1 - gl_uv[:, 1]  # glTF's top-left origin
    prims = []
    for chunk in np.array_split(np.arange(len(faces)), primitives):
        used, local = np.unique(faces[chunk], return_inverse=True)
        first = len(accessors)
        add(pos[used], "VEC3", 5126)
        add(normals[used], "VEC3", 5126)
        add(gl_uv[used], "VEC2", 5126)
        add(local.reshape(-1), "SCALAR", 5125)
        attributes = {"POSITION": first, "NORMAL": first + 1, "TEXCOORD_0": first + 2}
        prims.append({"attributes": attributes, "indices": first + 3, "material": 0})
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": prims}],
        "materials": [
            {
                "name": "bumpy",
                "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}},
                "normalTexture": {"index": 1},
            }
        ],
        "textures": [{"source": 0}, {"source": 1}],
        "images": [{"uri": "albedo.png"}, {"uri": "normal.png"}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js
    body += struct.pack("<II", len(blob), 0x004E4942) + bytes(blob)
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)


def print_pictures(out: Path) -> None:
    """Stage seconds of the validation and what its pictures cost (time and bytes)."""
    reports = sorted(out.glob("*.asset.json"))
    if not reports:
        return
    doc = json.loads(reports[0].read_text())
    stages = ", ".join(f"{k} {v:.2f} s" for k, v in doc["stage_seconds"].items())
    print(f"stages: {stages}")
    pictures = doc.get("pictures") or {}
    seconds = pictures.get("seconds") or {}
    views = pictures.get("views") or {}
    renders = [s for v in views.get("views", []) for s in v["seconds"].values()]
    print(
        f"pictures: UV maps {seconds.get('maps', 0.0):.2f} s; {len(views.get('views', []))} "
        f"picture views at {views.get('spp')} spp, {views.get('size')} px: "
        f"{seconds.get('views', 0.0):.2f} s, renders {', '.join(f'{s:.2f}' for s in renders)} s"
    )
    files = [p for p in out.iterdir() if p.name.endswith((".png", ".exr"))]
    total = sum(p.stat().st_size for p in files)
    print(f"pictures on disk: {len(files)} files, {total / 2**20:.2f} MiB")
    for m in pictures.get("maps", []):
        print(f"  UV picture {m['index']}: map {m['map_size']} shown {m['size']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rings", type=int, default=500)
    parser.add_argument("--segments", type=int, default=1000)
    parser.add_argument("--texture", type=int, default=4096)
    parser.add_argument("--views", type=int, default=14)
    parser.add_argument("--primitives", type=int, default=1)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--keep", type=Path, help="write the assets here and keep them")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        mesh = displaced_sphere(args.rings, args.segments)
        write_glb(folder / "model.glb", *mesh, primitives=args.primitives)
        write_textures(folder, args.texture)
        print(
            f"assets written in {time.perf_counter() - t:.1f} s: "
            f"{2 * args.rings * args.segments} triangles in {args.primitives} primitive(s), "
            f"{args.texture}^2 textures"
        )
        cli = [sys.executable, "-m", "nmcompare", "validate", str(folder / "model.glb")]
        flags = ["--views", str(args.views), "--size", str(args.size)]
        code, wall, rss, last = run_measured([*cli, "--out", str(folder / "out"), *flags])
        print(f"validate: exit {code}, {wall:.1f} s wall, peak RSS {rss:.2f} GiB; {last}")
        print_pictures(folder / "out")
        if args.profile:
            from nmcompare.assets.asset import AssetOptions, check_asset

            profile = cProfile.Profile()
            options = AssetOptions(views=args.views, size=args.size)
            profile.runcall(check_asset, folder / "model.glb", options)
            stats = pstats.Stats(profile).sort_stats("cumulative")
            stats.print_stats(r"nmcompare|mitsuba|moderngl", 25)


if __name__ == "__main__":
    main()
