"""The compiled MikkTSpace kernel and per-vertex split against their numpy references.

The compiled kernel calls libm's acos for corner angles; the numpy reference calls numpy's
arccos, which on some machines (SVML on AVX-512) differs in the last bit. With libm's acos
put into the reference (`libm_acos`) the two must agree bit for bit; with numpy's own they
must agree to float32 rounding, signs equal.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_tangents import (
    cube,
    folded_strip,
    grid,
    mirror_seam,
    off_pole_uv_fan,
    quad,
    strip_with_zero_uv_face,
    zero_uv_fan,
)

from nmcompare.core import tangents
from nmcompare.core.tangents import compute_tangents, split_by_corner_tangents
from nmcompare.data import MESHES
from nmcompare.io.mesh_files import load_mesh_file

_LIBM_ACOS = np.frompyfunc(math.acos, 1, 1)


@pytest.fixture
def libm_acos(monkeypatch):
    monkeypatch.setattr(tangents, "_arccos", lambda x: _LIBM_ACOS(x).astype(np.float64))


@pytest.fixture(scope="module", autouse=True)
def kernels_built():
    """The extension must be there: without it both backends would be numpy's."""
    from nmcompare.core import _tangent_kernels  # deferred: the compiled extension, built by pip

    return _tangent_kernels


def both(p, n, uv, f):
    ref = compute_tangents(p, n, uv, f, "mikktspace", backend="numpy")
    ours = compute_tangents(p, n, uv, f, "mikktspace", backend="compiled")
    return ref, ours


def assert_bit_identical(p, n, uv, f):
    ref, ours = both(p, n, uv, f)
    assert ours.dtype == np.float32 and ours.shape == ref.shape
    np.testing.assert_array_equal(ours.view(np.uint32), ref.view(np.uint32))


def angles(a, b):
    a, b = a[..., :3].astype(np.float64), b[..., :3].astype(np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.arctan2(cross, np.einsum("...i,...i", a, b))


# ------------------------------------------------------------------------------- meshes


def zero_area_triangles():
    """test_tangents' strip plus a triangle with two equal positions and a needle."""
    p, n, uv, f = strip_with_zero_uv_face()
    uv[2] = [0.0, 0.0]
    p = np.vstack([p, p[4], [0.5, 0, 0]])
    n = np.vstack([n, [0, 0, 1], [0, 0, 1]])
    uv = np.vstack([uv, [0.9, 0.9], [0.3, 0.2]])
    return p, n, uv, np.vstack([f, [3, 4, 6], [0, 1, 7]])


def polar_fan(k=200, normal_length=1.0):
    """k triangles round one welded vertex with polar UVs (u = angle, v = radius): the
    face tangents turn once round the vertex. Spoke i + k/2 is spoke i turned by pi about
    the normal (x, y negated exactly, z kept), so opposite faces have exactly opposite
    tangents once projected on the normal. Far more than 48 directions: the kernel's
    windowed search for opposite ones runs. normal_length 1.0009 (still "unit" to
    MikkTSpace's 1e-3, so used as given in float32) leaves each tangent a small normal
    component of the same sign, and no two are exactly opposite any more."""
    half = np.linspace(0, np.pi, k // 2, endpoint=False)
    spokes = np.stack([np.cos(half), np.sin(half), 2.0 * half / np.pi], 1)  # a helix
    spokes = np.vstack([spokes, spokes * [-1.0, -1.0, 1.0]])
    tris, uvs = [], []
    for i in range(k):
        j = (i + 1) % k
        tris += [[0, 0, 0], spokes[i], spokes[j]]
        uvs += [[0.5, 0.0], [i / k, 1.0], [(i + 1) / k, 1.0]]
    p = np.array(tris)
    n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    n[1::3] += 0.1 * p[1::3]
    n[2::3] += 0.1 * p[2::3]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p, n * normal_length, np.array(uvs), np.arange(len(p)).reshape(-1, 3)


def cylinder_seam(segments=8):
    """An open cylinder whose seam column is duplicated with u = 0 and u = 1: identical
    positions and normals, different UVs, so the seam must not weld."""
    ph = np.linspace(0, 2 * np.pi, segments + 1)
    ring = np.stack([np.cos(ph), np.sin(ph), np.zeros_like(ph)], 1)
    ring[-1] = ring[0]
    p = np.vstack([ring, ring + np.array([0.0, 0.0, 1.0])])
    n = np.vstack([ring, ring])
    uv = np.vstack([np.stack([ph / (2 * np.pi), np.zeros_like(ph)], 1)] * 2)
    uv[segments + 1 :, 1] = 1.0
    i = np.arange(segments)
    a, b, c, d = i, i + 1, i + 1 + segments + 1, i + segments + 1
    return p, n, uv, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def non_manifold_book():
    """Six triangles on one welded edge (0, 1), three running 0 -> 1 (one of them twice)
    and three 1 -> 0, all of one UV orientation: MikkTSpace pairs the k-th 0 -> 1
    half-edge with the k-th 1 -> 0 in face order, and the pairs decide the groups."""
    p = np.array(
        [[0, 0, 0], [0, 1, 0], [1, 0.5, 0], [-1, 0.5, 0.2], [0.2, 0.5, 1], [0.3, 0.5, -1],
         [-0.4, 0.7, 0.6]]
    )  # fmt: skip
    n = np.tile([0.0, 0.0, 1.0], (7, 1))
    uv = np.array([[0, 0], [0, 1], [1, 0.5], [-0.8, 0.4], [0.5, 0.9], [-0.2, 0.6], [-0.5, 0.3]])
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5], [0, 1, 2], [1, 0, 6]])
    return p, n, uv, f


def zero_uv_face_rounded():
    """Face 2's UVs collinear up to rounding (area 1.4e-17, not 0): zero to the relative
    test, not to an absolute one."""
    p, n, uv, f = strip_with_zero_uv_face()
    uv[2] = uv[1] + 0.3 * (uv[5] - uv[1])
    return p, n, uv, f


def lat_long_sphere(rings=12, segments=16, mirrored=True):
    """A UV sphere with poles: the north pole row is degenerate (bit-identical positions),
    the south row slivers (sin(pi) != 0); optionally u mirrored round the equator."""
    th, ph = np.meshgrid(
        np.linspace(0, np.pi, rings + 1), np.linspace(0, 2 * np.pi, segments + 1), indexing="ij"
    )
    p = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    p = p.reshape(-1, 3)
    u = 1 - np.abs(ph / np.pi - 1) if mirrored else ph / (2 * np.pi)
    uv = np.stack([u, 1 - th / np.pi], -1).reshape(-1, 2)
    idx = np.arange(len(p)).reshape(rings + 1, segments + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return p, p.copy(), uv, np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])


def with_zero_normal(mesh):
    p, n, uv, f = mesh
    n = n.copy()
    n[f[0, 1]] = 0.0
    return p, n, uv, f


def parallel_quad():
    p, _, uv, f = quad()
    return p, np.tile([1.0, 0.0, 0.0], (4, 1)), uv, f


def scaled(mesh, s):
    p, n, uv, f = mesh
    return p * s, n, uv, f


def file_mesh(name):
    m = load_mesh_file(MESHES / name, "test").mesh
    return m.positions, m.normals, m.uvs, m.faces


def grid_case(s, kw):
    return lambda: scaled(grid(6, 5, np.random.default_rng(3), **kw), s)


CASES = {
    "quad": lambda: quad(),
    "quad_mirrored": lambda: quad(True),
    "cube": lambda: cube()[:4],
    "mirror_seam": lambda: mirror_seam(False),
    "mirror_seam_symmetric": lambda: mirror_seam(True),
    "off_pole_uv_fan": off_pole_uv_fan,
    "folded_strip": folded_strip,
    "zero_uv_face": strip_with_zero_uv_face,
    "zero_area_triangles": zero_area_triangles,
    "zero_uv_fan": zero_uv_fan,
    "polar_fan": polar_fan,
    "polar_fan_long_normals": lambda: polar_fan(normal_length=1.0009),
    "cylinder_seam": cylinder_seam,
    "non_manifold_book": non_manifold_book,
    "zero_uv_face_rounded": zero_uv_face_rounded,
    "parallel_to_normal": parallel_quad,
    "zero_normal": lambda: with_zero_normal(quad()),
    "sphere": lat_long_sphere,
    "sphere_zero_normal": lambda: with_zero_normal(lat_long_sphere(mirrored=False)),
}
for _s in (1.0, 1e-4, 1e4, 1e-170, 1e170):
    CASES[f"grid_mirror_{_s:g}"] = grid_case(_s, {"mirror": True})
    CASES[f"grid_quantized_{_s:g}"] = grid_case(_s, {"quantize_uv": True})
for _path in sorted(MESHES.iterdir()):  # the packaged meshes: every file, every format
    CASES[f"file_{_path.stem}_{_path.suffix[1:]}"] = lambda name=_path.name: file_mesh(name)


@pytest.mark.parametrize("name", sorted(CASES))
def test_bit_identical_to_numpy_reference(name, libm_acos):
    assert_bit_identical(*CASES[name]())


@pytest.mark.parametrize(
    "name", ["sphere", "polar_fan", "off_pole_uv_fan", "file_mirrored_panel_obj"]
)
def test_close_to_numpy_reference_with_numpys_own_arccos(name):
    """Without the libm swap only the corner angles may differ in their last bit: frames
    agree to float32 rounding and every sign agrees."""
    ref, ours = both(*CASES[name]())
    np.testing.assert_array_equal(ours[..., 3], ref[..., 3])
    assert angles(ref, ours).max() <= 1e-6
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-6)


def test_cases_reach_the_kernels_hard_paths():
    """The meshes above do exercise what they are named for, as the numpy reference sees
    it: opposite directions left out of a group, adoption past the breadth-first layers,
    degenerate corners copying a frame."""
    p, n, uv, f = polar_fan()
    t = compute_tangents(p, n, uv, f, backend="numpy")
    # Without subgroups every centre corner would share one averaged frame.
    assert np.ptp(t[:, 0, :3], axis=0).max() > 0.5
    t = compute_tangents(*polar_fan(normal_length=1.0009), backend="numpy")
    assert np.ptp(t[:, 0], axis=0).max() == 0  # nothing exactly opposite: one frame
    p, n, uv, f = zero_uv_fan()
    t = compute_tangents(p, n, uv, f, backend="numpy")
    assert (t[:, 0, 3] == -1).all()  # all 100 apex corners adopted face 0's orientation
    p, n, uv, f = lat_long_sphere()
    q = p[f]
    degenerate = (q[:, 0] == q[:, 1]).all(1) | (q[:, 1] == q[:, 2]).all(1)
    degenerate |= (q[:, 0] == q[:, 2]).all(1)
    assert degenerate.sum() == 16


# ----------------------------------------------------------------------------- properties


@st.composite
def random_meshes(draw):
    """Bumpy grids (mirrored or not, zero-area UVs when quantised) with faces shuffled
    and rotated, some vertices duplicated (copies to be welded, or a UV seam), some faces made
    degenerate, some normals zeroed or left unnormalised, at a random power-of-ten scale."""
    nx, ny = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    p, n, uv, f = grid(nx, ny, rng, quantize_uv=draw(st.booleans()), mirror=draw(st.booleans()))
    f = f[rng.permutation(len(f))]
    f = np.take_along_axis(f, (np.arange(3) + rng.integers(0, 3, (len(f), 1))) % 3, axis=1)
    if draw(st.booleans()):  # duplicate vertices (a UV seam if moved), used by some faces
        dup = rng.choice(len(p), size=max(1, len(p) // 4), replace=False)
        base = len(p)
        p, n, uv = (np.vstack([a, a[dup]]) for a in (p, n, uv))
        if draw(st.booleans()):
            uv[base:] += 0.5
        remap = dict(zip(dup.tolist(), range(base, base + len(dup)), strict=True))
        use = rng.random(f.shape) < 0.5
        f = np.where(use, np.vectorize(lambda v: remap.get(v, v))(f), f)
    if draw(st.booleans()):  # degenerate faces: one corner moved onto another
        k = rng.choice(len(f), size=max(1, len(f) // 6), replace=False)
        p = p.copy()
        p[f[k, 1]] = p[f[k, 0]]
    if draw(st.booleans()):  # zero and unnormalised normals
        n = n * rng.uniform(0.5, 2.0, (len(n), 1))
        n[rng.random(len(n)) < 0.1] = 0.0
    scale = 10.0 ** draw(st.integers(-6, 6))
    return p * scale, n, uv, f


@settings(max_examples=60, deadline=None)
@given(random_meshes())
def test_property_bit_identical_on_random_meshes(mesh):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tangents, "_arccos", lambda x: _LIBM_ACOS(x).astype(np.float64))
        assert_bit_identical(*mesh)


@settings(max_examples=40, deadline=None)
@given(random_meshes(), st.sampled_from(tangents.METHODS))
def test_property_split_identical_to_numpy(mesh, method):
    p, n, uv, f = mesh
    t = compute_tangents(p, n, uv, f, method)
    ref = split_by_corner_tangents(p, n, uv, f, t, backend="numpy")
    ours = split_by_corner_tangents(p, n, uv, f, t, backend="compiled")
    for a, b in zip(ref, ours, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_split_signed_zero_and_w_only():
    p, n, uv, f = quad()
    t = np.zeros((2, 3, 4), np.float32)
    t[..., 0] = 1.0
    t[..., 3] = 1.0
    t[1, 1, 3] = -1.0  # same xyz, other w: split
    t[1, 0, 1] = -0.0  # -0.0 equals 0.0: no split
    _, _, _, tan, f2 = split_by_corner_tangents(p, n, uv, f, t, backend="compiled")
    assert len(tan) == 5
    np.testing.assert_array_equal(tan[f2], t)


# ---------------------------------------------------------------------- how it is loaded


def test_kernels_check_their_buffers(kernels_built):
    p, n, uv, f = quad()
    out = np.empty((2, 3, 4), np.float32)
    with pytest.raises(ValueError, match="positions"):
        kernels_built.mikktspace(4, 2, p.astype(np.float32), n, uv, f, out)
    with pytest.raises(ValueError, match="out"):
        kernels_built.mikktspace(4, 2, p, n, uv, f, np.empty((2, 3, 4)))
    with pytest.raises(ValueError, match="indexes outside"):
        kernels_built.mikktspace(4, 2, p, n, uv, f + 1, out)


def test_missing_extension_warns_and_falls_back_to_numpy(monkeypatch):
    p, n, uv, f = lat_long_sphere(4, 6)
    ref = compute_tangents(p, n, uv, f, backend="numpy")
    monkeypatch.setattr(tangents, "_KERNELS", [])
    monkeypatch.setitem(sys.modules, "nmcompare.core._tangent_kernels", None)  # import fails
    with pytest.warns(RuntimeWarning, match="not built"):
        t = compute_tangents(p, n, uv, f)
    np.testing.assert_array_equal(t, ref)
    with pytest.raises(ValueError, match="unknown tangent backend"):
        compute_tangents(p, n, uv, f, backend="numba")


def test_cli_import_does_not_load_the_kernels():
    code = (
        "import sys, nmcompare, nmcompare.cli, nmcompare.core.tangents\n"
        "assert 'nmcompare.core._tangent_kernels' not in sys.modules, 'loaded at import'\n"
        "import numpy as np\n"
        "from nmcompare.core.tangents import compute_tangents\n"
        "compute_tangents(np.eye(3), np.tile([0, 0, 1.0], (3, 1)), np.eye(3)[:, :2], [[0, 1, 2]])\n"
        "assert 'nmcompare.core._tangent_kernels' in sys.modules, 'not used'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
