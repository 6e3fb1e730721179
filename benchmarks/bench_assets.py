"""A production-sized asset end to end: a ~1M-triangle mesh with 4k albedo and normal map.

Run: `.venv/bin/python benchmarks/bench_assets.py [--rings 500] [--segments 1000]
[--texture 4096] [--keep DIR] [--principled]`.

Writes (in a temporary folder) a displaced UV sphere with a mirrored half as binary PLY, a
4096x4096 8-bit albedo PNG and a 16-bit normal-map PNG (Paeth-filtered rows, as image
editors write them) and a 256x256, 4 spp scene using them. Then it times the prepare
stages in-process (load, tangents, convexity, textures) and runs `nmcompare render` and
`nmcompare validate` (all four modes) as subprocesses, printing wall seconds and peak RSS
of each (os.wait4, from a small launcher: see LAUNCHER). Limits: everything
completes, peak RSS under 4 GiB, prepare under 15 s. Figures on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np
import yaml

GIB = 2**30
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def displaced_sphere(rings: int, segments: int):
    """A bumpy UV sphere (not convex), u mirrored around the equator: 2 * rings * segments
    triangles, area-weighted vertex normals."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    r = 1.0 + 0.04 * np.sin(9 * th) * np.cos(7 * ph)
    pos = np.stack([r * np.sin(th) * np.cos(ph), r * np.sin(th) * np.sin(ph), r * np.cos(th)], -1)
    pos = pos.reshape(-1, 3)
    u = 1.0 - np.abs(ph / np.pi - 1.0)
    uv = np.stack([u, 1.0 - th / np.pi], -1).reshape(-1, 2)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    p = pos[faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    normals = np.zeros_like(pos)
    for k in range(3):
        np.add.at(normals, faces[:, k], fn)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 0, normals / np.maximum(length, 1e-300), pos)
    return pos, normals, uv, faces


def write_ply(path: Path, pos, normals, uv, faces) -> None:
    vert = np.empty(len(pos), [(n, "<f4") for n in ("x", "y", "z", "nx", "ny", "nz", "u", "v")])
    for k, n in enumerate("xyz"):
        vert[n] = pos[:, k]
        vert["n" + n] = normals[:, k]
    vert["u"], vert["v"] = uv[:, 0], uv[:, 1]
    face = np.empty(len(faces), [("n", "u1"), ("i", "<i4", 3)])
    face["n"], face["i"] = 3, faces
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(pos)}\n"
        + "".join(f"property float {n}\n" for n in vert.dtype.names)
        + f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as file:
        file.write(header.encode("ascii"))
        file.write(vert.tobytes())
        file.write(face.tobytes())


def write_png16_paeth(path: Path, img: np.ndarray) -> None:
    """16-bit RGB PNG, every row Paeth-filtered (vectorised: filtering needs no recursion)."""
    h, w, c = img.shape
    raw = img.astype(">u2").view(np.uint8).reshape(h, w * c * 2).astype(np.int16)
    bpp = c * 2
    a, b, cc = (np.zeros_like(raw) for _ in range(3))
    a[:, bpp:], b[1:], cc[1:, bpp:] = raw[:, :-bpp], raw[:-1], raw[:-1, :-bpp]
    p = a + b - cc
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - cc)
    pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, cc))
    del a, b, cc, p, pa, pb, pc
    rows = np.concatenate([np.full((h, 1), 4, np.int16), (raw - pred) % 256], axis=1)

    def chunk(kind, data):
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0)
    idat = zlib.compress(rows.astype(np.uint8).tobytes(), 6)
    path.write_bytes(
        PNG_SIGNATURE + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    )


def write_textures(folder: Path, n: int) -> None:
    from PIL import Image

    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    albedo = np.stack([x, y, 0.5 + 0.5 * np.sin(40 * x) * np.cos(30 * y)], -1)
    Image.fromarray((albedo * 255).astype(np.uint8)).save(folder / "albedo.png", compress_level=1)
    del albedo
    tilt = 0.3 * np.stack([np.sin(60 * x), np.cos(45 * y)], -1)
    nz = np.sqrt(1.0 - (tilt**2).sum(-1, keepdims=True))
    normal = np.concatenate([tilt, nz], -1) * 0.5 + 0.5
    write_png16_paeth(folder / "normal.png", np.round(normal * 65535).astype(np.uint16))


def write_scene(folder: Path, principled: bool = False) -> Path:
    scene = {
        "name": "bench",
        "camera": {
            "origin": [0.0, 1.0, 3.5],
            "target": [0.0, 0.0, 0.0],
            "up": [0.0, 1.0, 0.0],
            "fov": 40,
            "width": 256,
            "height": 256,
        },
        "render": {"spp": 4, "seed": 0, "max_depth": "auto"},
        "objects": [{"mesh": "mesh.ply", "albedo": "albedo.png", "normal_map": "normal.png"}],
        "lights": [{"type": "directional", "direction": [-1.0, -1.0, -0.5]}],
        "modes": ["flat", "no_tangent", "mitsuba", "tbn"],
    }
    if principled:  # every material texture at full size (the albedo's texels stand in)
        scene["objects"][0].update(
            material="principled",
            roughness="albedo.png",
            metallic="albedo.png",
            emission="albedo.png",
            emission_factor=[0.1, 0.1, 0.1],
        )
    path = folder / "scene.yaml"
    path.write_text(yaml.safe_dump(scene))
    return path


def prepare_stages(scene_path: Path) -> dict[str, float]:
    """The stages of `scene.prepare_objects`, timed one by one (same calls, same order)."""
    from nmcompare.core import meshes
    from nmcompare.core.meshes import Mesh
    from nmcompare.core.tangents import split_by_corner_tangents
    from nmcompare.io.textures import load_albedo, load_normal_map
    from nmcompare.scene.config import load_config
    from nmcompare.scene.prepare import corner_tangents, load_object_mesh

    config = load_config(scene_path)
    obj = config.scene.objects[0]
    times = {}
    t = time.perf_counter()
    mesh, supplied = load_object_mesh(config, 0)
    times["load"] = time.perf_counter() - t
    t = time.perf_counter()
    corner = corner_tangents(mesh, obj.tangents, supplied)
    positions, normals, uvs, _, faces = split_by_corner_tangents(
        mesh.positions, mesh.normals, mesh.uvs, mesh.faces, corner
    )
    mesh = Mesh(positions, normals, uvs, faces.astype(np.int64))
    times["tangents"] = time.perf_counter() - t
    t = time.perf_counter()
    convex = meshes.is_convex(mesh)
    times["convexity"] = time.perf_counter() - t
    t = time.perf_counter()
    load_albedo(obj.albedo, config.resolve(obj.albedo), "albedo")
    load_normal_map(obj.normal_map, config.resolve(obj.normal_map), "normal_map", "opengl", 1.0)
    times["textures"] = time.perf_counter() - t
    print(
        f"  mesh after split: {len(mesh.positions)} vertices, {len(mesh.faces)} faces, "
        f"convex={convex}"
    )
    return times


LAUNCHER = (
    "import os, subprocess, sys\n"
    "proc = subprocess.Popen(sys.argv[2:])\n"
    "_, status, usage = os.wait4(proc.pid, 0)\n"
    "open(sys.argv[1], 'w').write(str(usage.ru_maxrss))\n"
    "sys.exit(os.waitstatus_to_exitcode(status))\n"
)
"""Runs the measured command from a small process. Linux's exec keeps the high-water RSS of
the memory it replaces, and Python's subprocess starts children with vfork, so a child of
this script reports at least this script's own peak (about 2.6 GiB after the in-process
prepare) as its ru_maxrss; a child of the launcher starts from the launcher's ~10 MB."""


def run_measured(args: list[str]) -> tuple[int, float, float, str]:
    """(exit code, wall seconds, peak RSS GiB, last output line) of one child process."""
    with tempfile.TemporaryDirectory() as tmp:
        rss_file = Path(tmp) / "maxrss"
        t = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-c", LAUNCHER, str(rss_file), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        wall = time.perf_counter() - t
        maxrss_kib = int(rss_file.read_text())
    lines = [line for line in proc.stdout.strip().splitlines() if line.strip()] or [""]
    return proc.returncode, wall, maxrss_kib * 1024 / GIB, lines[-1][:160]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rings", type=int, default=500)
    parser.add_argument("--segments", type=int, default=1000)
    parser.add_argument("--texture", type=int, default=4096)
    parser.add_argument("--keep", type=Path, help="write the assets here and keep them")
    parser.add_argument(
        "--principled",
        action="store_true",
        help="material: principled with 4k roughness, metallic and emission textures too",
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        write_ply(folder / "mesh.ply", *displaced_sphere(args.rings, args.segments))
        write_textures(folder, args.texture)
        scene = write_scene(folder, args.principled)
        print(
            f"assets written in {time.perf_counter() - t:.1f} s: "
            f"{2 * args.rings * args.segments} triangles, {args.texture}^2 textures"
        )

        times = prepare_stages(scene)
        prepare = sum(times.values())
        print(
            "prepare (in-process): "
            + ", ".join(f"{k} {v:.2f} s" for k, v in times.items())
            + f"; total {prepare:.2f} s (limit 15 s)"
        )

        cli = [sys.executable, "-m", "nmcompare"]
        worst = 0.0
        for name, extra in (("render", []), ("validate", [])):
            code, wall, rss, last = run_measured(
                [*cli, name, str(scene), "--out", str(folder / "out"), *extra]
            )
            worst = max(worst, rss)
            print(
                f"{name}: exit {code}, {wall:.1f} s wall (includes its own prepare), "
                f"peak RSS {rss:.2f} GiB; last line: {last}"
            )
        verdict = "meets" if worst < 4 and prepare < 15 else "MISSES"
        print(
            f"peak RSS {worst:.2f} GiB (limit 4 GiB), prepare {prepare:.2f} s: {verdict} "
            "the limits (shared machine: figures are noisy)"
        )


if __name__ == "__main__":
    main()
