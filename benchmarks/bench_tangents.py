"""Time the tangent methods on mirrored UV spheres, and MikkTSpace against its C original.

Run: `.venv/bin/python benchmarks/bench_tangents.py [--sizes 200x250,632x792] [--repeat 5]
[--c-source PATH/mikktspace.c] [--cold]`.

For each sphere (rings x segments, 2 * rings * segments triangles; the defaults are 100k
and 1M triangles; keep segments even, or the mirror line at longitude pi falls inside a
column of faces and folds their UVs) prints the median wall time (and CPU time of the
thread) of `face`, `vertex`, `mikktspace` on the compiled backend and `mikktspace` on the
numpy backend, each called from float64 arrays as nmcompare calls them (input checks
included).

`--c-source` compiles the given mikktspace.c (mmikk/MikkTSpace; not shipped with
nmcompare, bring your own copy) with a small driver of this script's own (DRIVER) by
`gcc -O2` into a temporary folder, loads it with ctypes and times `genTangSpaceDefault`
on the same meshes: the driver hands MikkTSpace the same indexed vertices (as float32,
the type of its interface) and MikkTSpace welds them itself. Only the C call is timed
(the float32 copies are made beforehand). It also prints how far nmcompare's tangents are
from C's: the angle between them per corner and the share of corners whose sign differs.

`--cold` also times each backend's first call in a fresh Python process: nmcompare is
imported before the clock starts, the compiled kernels are imported inside the timed call
(they load on first use); nothing is compiled at run time, so there is no cache to warm.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nmcompare.core.meshes import mirrored_uv_sphere
from nmcompare.core.tangents import compute_tangents

DRIVER = r"""
#include "mikktspace.h"

/* The mesh the callbacks read: indexed vertices, like nmcompare's inputs. */
typedef struct {
    const float *pos, *nrm, *uv;
    const int *faces;
    int nfaces;
    float *out; /* per corner: x, y, z, sign */
} nm_mesh;

static int nm_faces(const SMikkTSpaceContext *c) { return ((nm_mesh *)c->m_pUserData)->nfaces; }
static int nm_verts(const SMikkTSpaceContext *c, const int f) { (void)c; (void)f; return 3; }

static void nm_copy(float *dst, const float *src, int width, const nm_mesh *m, int f, int v)
{
    int i = m->faces[3 * f + v];
    for (int k = 0; k < width; k++)
        dst[k] = src[width * i + k];
}

static void nm_pos(const SMikkTSpaceContext *c, float o[], const int f, const int v)
{
    const nm_mesh *m = c->m_pUserData;
    nm_copy(o, m->pos, 3, m, f, v);
}
static void nm_nrm(const SMikkTSpaceContext *c, float o[], const int f, const int v)
{
    const nm_mesh *m = c->m_pUserData;
    nm_copy(o, m->nrm, 3, m, f, v);
}
static void nm_uv(const SMikkTSpaceContext *c, float o[], const int f, const int v)
{
    const nm_mesh *m = c->m_pUserData;
    nm_copy(o, m->uv, 2, m, f, v);
}
static void nm_set(const SMikkTSpaceContext *c, const float t[], const float s, const int f,
                   const int v)
{
    float *o = ((nm_mesh *)c->m_pUserData)->out + 4 * (3 * f + v);
    o[0] = t[0];
    o[1] = t[1];
    o[2] = t[2];
    o[3] = s;
}

int nm_run(const float *pos, const float *nrm, const float *uv, const int *faces, int nfaces,
           float *out)
{
    nm_mesh m = {pos, nrm, uv, faces, nfaces, out};
    SMikkTSpaceInterface iface = {0};
    iface.m_getNumFaces = nm_faces;
    iface.m_getNumVerticesOfFace = nm_verts;
    iface.m_getPosition = nm_pos;
    iface.m_getNormal = nm_nrm;
    iface.m_getTexCoord = nm_uv;
    iface.m_setTSpaceBasic = nm_set;
    SMikkTSpaceContext ctx = {&iface, &m};
    return genTangSpaceDefault(&ctx);
}
"""


def build_c(source: Path, folder: Path) -> ctypes.CDLL:
    """mikktspace.c + DRIVER as a shared library (gcc -O2), loaded with ctypes."""
    source = source.resolve()
    if not (source.parent / "mikktspace.h").is_file():
        sys.exit(f"{source.parent / 'mikktspace.h'} is missing: it must sit beside the .c file")
    driver = folder / "nm_driver.c"
    driver.write_text(DRIVER)
    lib = folder / "libnm_mikktspace.so"
    cmd = ["gcc", "-O2", "-shared", "-fPIC", "-I", str(source.parent), str(source), str(driver)]
    subprocess.run([*cmd, "-o", str(lib), "-lm"], check=True)
    dll = ctypes.CDLL(str(lib))
    dll.nm_run.restype = ctypes.c_int
    dll.nm_run.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int, ctypes.c_void_p]
    return dll


def c_tangents(dll: ctypes.CDLL, pos, nrm, uv, faces):
    """A callable running MikkTSpace's C code on float32 copies made beforehand."""
    p32, n32, t32 = (np.ascontiguousarray(a, np.float32) for a in (pos, nrm, uv))
    f32 = np.ascontiguousarray(faces, np.int32)
    out = np.zeros((len(faces), 3, 4), np.float32)

    def run():
        ok = dll.nm_run(p32.ctypes.data, n32.ctypes.data, t32.ctypes.data, f32.ctypes.data,
                        len(f32), out.ctypes.data)  # fmt: skip
        if not ok:
            raise RuntimeError("genTangSpaceDefault failed (out of memory?)")
        return out

    return run


def median_time(fn, repeat: int) -> tuple[float, float]:
    """Median wall and median CPU seconds of this thread (the CPU time is less disturbed
    by other processes on a shared machine; every implementation here is one thread)."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def angles_to(ref: np.ndarray, ours: np.ndarray) -> dict:
    """Angle (radians) between two sets of corner tangents and the share of sign flips."""
    a = ref[..., :3].reshape(-1, 3).astype(np.float64)
    b = ours[..., :3].reshape(-1, 3).astype(np.float64)
    ang = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
    sign = np.sign(ref[..., 3].ravel()) != np.sign(ours[..., 3].ravel())
    return {
        "max": float(ang.max()),
        "p999": float(np.quantile(ang, 0.999)),
        "over_1e-3": float(np.mean(ang > 1e-3)),
        "sign": float(sign.mean()),
    }


COLD = """
import sys, time
sys.path.insert(0, {bench!r})
from bench_tangents import mirrored_uv_sphere
from nmcompare.tangents import compute_tangents
mesh = mirrored_uv_sphere({rings}, {segments})
t, c = time.perf_counter(), time.thread_time()
compute_tangents(*mesh, "mikktspace", backend={backend!r})
print(time.perf_counter() - t, time.thread_time() - c)
"""


def cold_time(rings, segments, backend) -> tuple[float, float]:
    """Wall and CPU seconds of the first call in a fresh process: the compiled kernels
    are imported inside the timed call (nothing is compiled at run time; there is no JIT
    cache to warm); the mesh is made before the clock starts."""
    code = COLD.format(
        bench=str(Path(__file__).parent), rings=rings, segments=segments, backend=backend
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    wall, cpu = out.stdout.strip().splitlines()[-1].split()
    return float(wall), float(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="200x250,632x792", help="RINGSxSEGMENTS,...")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--c-source", type=Path, help="mikktspace.c to build and compare")
    parser.add_argument("--cold", action="store_true", help="also time first calls")
    args = parser.parse_args()
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    print(
        f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; median of "
        f"{args.repeat} runs after one warm-up; wall seconds (CPU seconds of the thread)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        dll = build_c(args.c_source, Path(tmp)) if args.c_source else None
        rows = []
        for rings, segments in sizes:
            mesh = mirrored_uv_sphere(rings, segments)
            nf = len(mesh[3])
            runs = {
                "face": lambda m=mesh: compute_tangents(*m, "face"),
                "vertex": lambda m=mesh: compute_tangents(*m, "vertex"),
                "mikktspace": lambda m=mesh: compute_tangents(*m, "mikktspace"),
                "mikktspace numpy": lambda m=mesh: compute_tangents(*m, backend="numpy"),
            }
            if dll is not None:
                runs["mikktspace.c"] = c_tangents(dll, *mesh)
            row = {"triangles": nf, "wall": {}, "cpu": {}}
            if args.cold:
                for name, be in (("mikktspace", "compiled"), ("mikktspace numpy", "numpy")):
                    row["wall"][name + " cold"], row["cpu"][name + " cold"] = cold_time(
                        rings, segments, be
                    )
            for name, fn in runs.items():
                fn()  # warm-up
                row["wall"][name], row["cpu"][name] = median_time(fn, args.repeat)
            rows.append(row)
            cells = ", ".join(
                f"{k} {row['wall'][k]:.3f} ({row['cpu'][k]:.3f})" for k in row["wall"]
            )
            print(f"{nf} triangles: {cells}")
            if dll is not None:
                d = angles_to(runs["mikktspace.c"]().copy(), compute_tangents(*mesh))
                print(
                    f"  compiled vs mikktspace.c: max angle {d['max']:.3g} rad, 99.9% under "
                    f"{d['p999']:.3g} rad, {100 * d['over_1e-3']:.4f}% of corners over 1e-3 "
                    f"rad, signs differ at {100 * d['sign']:.4f}%"
                )
        for clock in ("wall", "cpu"):
            if dll is not None:
                for row in rows:
                    t = row[clock]
                    print(
                        f"{clock}: {row['triangles']} triangles: compiled / C = "
                        f"{t['mikktspace'] / t['mikktspace.c']:.2f}, numpy / C = "
                        f"{t['mikktspace numpy'] / t['mikktspace.c']:.2f}"
                    )
            if len(rows) >= 2:
                a, b = rows[0][clock], rows[-1][clock]
                growth = ", ".join(f"{k} {b[k] / a[k]:.2f}x" for k in a)
                print(
                    f"{clock}: growth {rows[0]['triangles']} -> {rows[-1]['triangles']} "
                    f"triangles: {growth}"
                )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
