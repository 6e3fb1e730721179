"""The OpenGL reference: pixel-aligned with Mitsuba, same texels, analytic shading and TBN."""

from __future__ import annotations

import numpy as np
import pytest

from nmcompare.checks import raster as R
from nmcompare.core.conventions import FLAT_TEXEL, encode_normals, uv_to_mitsuba

W, H = 64, 48  # non-square on purpose: an aspect or fov-axis bug shows up as misalignment
CAM = R.RasterCamera(
    origin=(3.0, 2.2, 4.0),
    target=(0.1, -0.05, 0.0),
    up=(0.0, 1.0, 0.0),
    fov_x=40.0,
    width=W,
    height=H,
)


def rotation(ax: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][ax]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def cube(rot: np.ndarray | None = None, sign: float = 1.0):
    """Unit cube, 24 vertices, 12 faces; per face u along T, v along cross(N, T) (w = +1).

    With sign = -1 the v axis is reversed (v along -cross(N, T)) and w = -1: a mirrored island
    whose geometry, u and tangent are unchanged.
    """
    pos, nrm, uv, tan, faces = [], [], [], [], []
    for ax in range(3):
        for s in (1.0, -1.0):
            n = np.zeros(3)
            n[ax] = s
            t = np.zeros(3)
            t[(ax + 1) % 3] = 1.0
            b = sign * np.cross(n, t)
            base = len(pos)
            corners = [(0, 0), (1, 0), (1, 1), (0, 1)]
            if sign < 0:  # keep the winding (outward geometric normal) with v reversed
                corners = [(0, 1), (1, 1), (1, 0), (0, 0)]
            for u, v in corners:
                pos.append(0.5 * n + (u - 0.5) * t + (v - 0.5) * b)
                nrm.append(n)
                uv.append((u, v))
                tan.append((*t, sign))
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    pos, nrm, uv, tan = (np.array(a, np.float64) for a in (pos, nrm, uv, tan))
    if rot is not None:
        pos, nrm = pos @ rot.T, nrm @ rot.T
        tan[:, :3] = tan[:, :3] @ rot.T
    return pos, nrm, uv, tan, np.array(faces, np.uint32)


ROT = rotation(0, 0.3) @ rotation(1, 0.5)
# Light travel direction: of the three cube faces CAM sees, it lights two (cos 0.84, 0.53)
# and just misses the third (cos -0.105), whose tangent points toward the light (0.84).
SIDE_LIGHT = np.array([-0.1602, -0.654, -0.7394])


def cube_object(**kw) -> R.RasterObject:
    pos, nrm, uv, tan, faces = cube(ROT, kw.pop("sign", 1.0))
    uv = kw.pop("uv_map", lambda x: x)(uv)
    return R.RasterObject(pos, nrm, uv, tan, faces, **kw)


def interior(prim: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Covered pixels whose 3x3 neighbourhood is one triangle (no silhouette or face edge)."""
    p = np.pad(np.where(mask, prim, -1), 1, constant_values=-1)
    same = np.ones(mask.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            same &= p[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W] == prim
    return same & mask


def face_normals(obj: R.RasterObject) -> np.ndarray:
    p = obj.positions[obj.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


# ---------------------------------------------------------------------------------------
# Mitsuba side
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mi():
    from nmcompare.core.backend import load_mitsuba
    from nmcompare.core.errors import UserError

    try:
        return load_mitsuba()
    except UserError as err:
        pytest.skip(f"Mitsuba unavailable: {err}")


def mitsuba_render(mi, obj: R.RasterObject, bsdf: dict, integrator: dict, emitters=()):
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh(
        "m",
        len(obj.positions),
        len(obj.faces),
        props,
        has_vertex_normals=True,
        has_vertex_texcoords=True,
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(obj.positions.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(obj.normals.astype(np.float32).ravel())
    params["vertex_texcoords"] = mi.Float(uv_to_mitsuba(obj.uvs).astype(np.float32).ravel())
    params["faces"] = mi.UInt32(obj.faces.astype(np.uint32).ravel())
    params.update()
    sensor = CAM.to_mitsuba()
    sensor["film"] = {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}}
    sensor["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
    scene = {"type": "scene", "sensor": sensor, "shape": mesh, "integrator": integrator}
    for k, e in enumerate(emitters):
        scene[f"emitter{k}"] = e
    return np.array(mi.render(mi.load_dict(scene)), np.float64)


def bitmap(mi, image: np.ndarray, filter_type: str) -> dict:
    return {
        "type": "bitmap",
        "data": mi.TensorXf(image.astype(np.float32)),
        "raw": True,
        "filter_type": filter_type,
    }


AOVS = {"type": "aov", "aovs": "pos:position,uv:uv,alb:albedo,pi:prim_index,gn:geo_normal"}


def split_aovs(img: np.ndarray) -> dict:
    return {
        "position": img[..., 0:3],
        "uv": img[..., 3:5],
        "albedo": img[..., 5:8],
        "prim": np.where(np.any(img[..., 0:3] != 0, axis=-1), img[..., 8], -1).astype(int),
        "geo_normal": img[..., 9:12],
    }


# ---------------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------------


def test_alignment_with_mitsuba(mi):
    obj = cube_object()
    r = R.rasterize(CAM, [obj])
    m = split_aovs(mitsuba_render(mi, obj, {"type": "diffuse"}, AOVS))

    # Same coverage and the same triangle at every pixel centre away from edges.
    assert r.mask.sum() > 300
    inner = interior(r.prim_id, r.mask)
    assert inner.sum() > 150
    np.testing.assert_array_equal(r.prim_id[inner], m["prim"][inner])
    assert np.array_equal(r.object_id[r.mask], np.zeros(r.mask.sum(), np.int32))
    assert np.all(r.object_id[~r.mask] == -1) and np.all(r.prim_id[~r.mask] == -1)

    # Both hit points project onto the pixel centre through the camera model.
    centres = np.stack(np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5), axis=-1)[inner]
    for pos in (r.position[inner], m["position"][inner]):
        assert np.abs(CAM.world_to_pixel(pos) - centres).max() < 0.01

    # World positions agree to a small fraction of the pixel footprint at that depth.
    dist = np.linalg.norm(m["position"][inner] - np.asarray(CAM.origin), axis=-1)
    footprint = 2.0 * dist * np.tan(np.radians(CAM.fov_x) / 2.0) / W
    err = np.linalg.norm(r.position[inner] - m["position"][inner], axis=-1)
    assert (err / footprint).max() < 0.05
    np.testing.assert_allclose(r.distance[inner], dist, rtol=1e-5)

    # UVs: the raster stores OpenGL UVs, Mitsuba reports its bitmap UVs (u, 1 - v).
    np.testing.assert_allclose(uv_to_mitsuba(r.uv[inner]), m["uv"][inner], atol=1e-4)
    np.testing.assert_allclose(r.geo_normal[inner], m["geo_normal"][inner], atol=1e-5)


def test_nearest_texels_identical_to_mitsuba(mi):
    rng = np.random.default_rng(1)
    tex = rng.random((5, 7, 3)).astype(np.float32)  # rows != cols: a transposed lookup fails
    # UVs outside [0, 1], negative too: Mitsuba's repeat wrap must agree.
    obj = cube_object(albedo=tex, filter="nearest", uv_map=lambda uv: uv * 1.7 - 0.35)
    r = R.rasterize(CAM, [obj])
    m = split_aovs(
        mitsuba_render(
            mi, obj, {"type": "diffuse", "reflectance": bitmap(mi, tex, "nearest")}, AOVS
        )
    )
    inner = interior(r.prim_id, r.mask)
    # Skip pixel centres within 1e-3 texel of a texel edge: there float rounding decides.
    st = m["uv"] * np.array([tex.shape[1], tex.shape[0]])
    safe = inner & np.all(np.abs(st - np.rint(st)) > 1e-3, axis=-1)
    assert safe.sum() > 0.95 * inner.sum() > 140
    assert np.array_equal(r.albedo[safe], m["albedo"][safe])
    # And each one is a texel of the image, not a blend.
    texels = {tuple(t) for t in tex.reshape(-1, 3)}
    assert all(tuple(a) in texels for a in r.albedo[safe])
    # A flipped (bottom-left origin) upload would fetch other texels on most pixels.
    flipped = tex[::-1]
    iy = np.floor(st[..., 1]).astype(int) % tex.shape[0]
    ix = np.floor(st[..., 0]).astype(int) % tex.shape[1]
    assert np.mean(np.any(flipped[iy, ix][safe] != r.albedo[safe], axis=-1)) > 0.5


def test_bilinear_matches_mitsuba(mi):
    rng = np.random.default_rng(2)
    tex = rng.random((6, 9, 3)).astype(np.float32)
    obj = cube_object(albedo=tex, filter="bilinear", uv_map=lambda uv: uv * 1.3 - 0.15)
    r = R.rasterize(CAM, [obj])
    bsdf = {"type": "diffuse", "reflectance": bitmap(mi, tex, "bilinear")}
    m = split_aovs(mitsuba_render(mi, obj, bsdf, AOVS))
    inner = interior(r.prim_id, r.mask)
    np.testing.assert_allclose(r.albedo[inner], m["albedo"][inner], atol=2e-5)
    assert np.ptp(r.albedo[inner]) > 0.3  # the texture really varies over the image


@pytest.mark.parametrize("kind", ["directional", "point"])
def test_direct_lighting_matches_mitsuba(mi, kind):
    albedo = np.array([0.7, 0.5, 0.3], np.float32)
    obj = cube_object(albedo=albedo.reshape(1, 1, 3))
    if kind == "directional":
        light = R.DirectionalLight(direction=tuple(SIDE_LIGHT), irradiance=(2.0, 1.5, 1.0))
        emitter = {
            "type": "directional",
            "direction": [float(x) for x in light.direction],
            "irradiance": {"type": "rgb", "value": list(light.irradiance)},
        }
    else:
        light = R.PointLight(position=(1.5, 2.5, 2.0), intensity=(8.0, 6.0, 4.0))
        emitter = {
            "type": "point",
            "position": list(light.position),
            "intensity": {"type": "rgb", "value": list(light.intensity)},
        }
    r = R.rasterize(CAM, [obj], [light])
    integrator = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
    bsdf = {"type": "diffuse", "reflectance": {"type": "rgb", "value": albedo.tolist()}}
    img = mitsuba_render(mi, obj, bsdf, integrator, [emitter])[..., :3]
    inner = interior(r.prim_id, r.mask)
    assert np.count_nonzero(img[inner].sum(-1) > 0) > 100  # some lit faces in view
    np.testing.assert_allclose(r.direct[inner], img[inner], rtol=1e-4, atol=1e-6)


def test_lambert_flat_map_analytic():
    albedo = np.array([0.7, 0.5, 0.3])
    obj = cube_object(albedo=albedo.reshape(1, 1, 3), normal_map=np.array(FLAT_TEXEL))
    d = SIDE_LIGHT
    e = np.array([2.0, 1.5, 1.0])
    point = R.PointLight(position=(1.5, 2.5, 2.0), intensity=(8.0, 6.0, 4.0))
    r = R.rasterize(CAM, [obj], [R.DirectionalLight(d, e)])
    assert r.mask.sum() > 300
    ng = face_normals(obj)[r.prim_id[r.mask]]
    to_l = -d / np.linalg.norm(d)
    cos = np.maximum(ng @ to_l, 0.0)
    expected = albedo / np.pi * e * cos[:, None]
    np.testing.assert_allclose(r.direct[r.mask], expected, rtol=1e-5, atol=1e-7)
    assert np.count_nonzero(cos == 0) > 20 and np.count_nonzero(cos > 0.3) > 50
    np.testing.assert_allclose(np.linalg.norm(r.normal[r.mask], axis=-1), 1.0, atol=1e-6)

    # Point light: E = I / d^2 at the shaded point, l toward the light; lights add up.
    r2 = R.rasterize(CAM, [obj], [R.DirectionalLight(d, e), point])
    to_light = np.asarray(point.position) - r2.position[r2.mask]
    d2 = np.sum(to_light**2, axis=-1)
    cos_p = np.maximum(np.sum(ng * to_light, axis=-1) / np.sqrt(d2), 0.0)
    expected2 = expected + albedo / np.pi * np.asarray(point.intensity) * (cos_p / d2)[:, None]
    np.testing.assert_allclose(r2.direct[r2.mask], expected2, rtol=1e-5, atol=1e-7)


def tilted_object(n_ts: np.ndarray, sign: float = 1.0, **kw) -> R.RasterObject:
    texel = encode_normals(n_ts / np.linalg.norm(n_ts)).astype(np.float32)
    return cube_object(normal_map=texel.reshape(1, 1, 3), sign=sign, **kw)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_tilted_normal_rotated_analytically(sign):
    n_ts = np.array([0.3, -0.45, 0.84])
    n_ts /= np.linalg.norm(n_ts)
    obj = tilted_object(n_ts, sign)
    r = R.rasterize(CAM, [obj])
    mask = r.mask
    f = obj.faces[r.prim_id[mask], 0]
    n = obj.normals[f]
    t = obj.tangents[f, :3]
    b = sign * np.cross(n, t)  # B = w * cross(N, T)
    expected = t * n_ts[0] + b * n_ts[1] + n * n_ts[2]
    assert angle(r.normal[mask], expected).max() < 1e-4
    # The tangent output: the TBN's T and the sign w.
    assert angle(r.tangent[mask, :3], t).max() < 1e-4
    assert np.all(r.tangent[mask, 3] == sign)
    # The lab's B = cross(T, N) would give a different normal wherever n_ts.y != 0 ...
    lab = t * n_ts[0] + np.cross(t, n) * n_ts[1] + n * n_ts[2]
    wrong = angle(r.normal[mask], lab)
    if sign > 0:
        assert wrong.min() > 0.5  # ... off by 2 * asin(0.45), about 0.93 rad
    else:
        assert wrong.max() < 1e-4  # ... and on a mirrored island it happens to agree


def test_handedness_flips_green():
    a = 0.4
    n_ts = np.array([0.0, np.sin(a), np.cos(a)])  # tilted toward +green only
    results = {}
    for sign in (1.0, -1.0):
        obj = tilted_object(n_ts, sign)
        r = R.rasterize(CAM, [obj])
        f = obj.faces[r.prim_id[r.mask], 0]
        b0 = np.cross(obj.normals[f], obj.tangents[f, :3])  # cross(N, T), the w = +1 bitangent
        results[sign] = np.sum(r.normal[r.mask] * b0, axis=-1)
    np.testing.assert_allclose(results[1.0], np.sin(a), atol=1e-5)
    np.testing.assert_allclose(results[-1.0], -np.sin(a), atol=1e-5)


def test_self_shadow_by_geometric_normal():
    # A tilt of 0.6 rad toward +T makes n.l > 0 on faces slightly turned away from the light:
    # those must stay black, as a path tracer's shadow ray off a convex object sees.
    n_ts = np.array([np.sin(0.6), 0.0, np.cos(0.6)])
    obj = tilted_object(n_ts, albedo=np.ones((1, 1, 3)))
    d = SIDE_LIGHT
    r = R.rasterize(CAM, [obj], [R.DirectionalLight(d, (1.0, 1.0, 1.0))])
    to_l = -d / np.linalg.norm(d)
    ng = face_normals(obj)[r.prim_id[r.mask]]
    n_dot_l = r.normal[r.mask] @ to_l
    away = (ng @ to_l) <= 0
    assert np.count_nonzero(away & (n_dot_l > 0.05)) > 10
    assert np.all(r.direct[r.mask][away] == 0)
    lit = ~away
    np.testing.assert_allclose(
        r.direct[r.mask][lit][:, 0], np.maximum(n_dot_l[lit], 0) / np.pi, rtol=1e-5, atol=1e-7
    )


def test_gram_schmidt_and_ids_for_two_objects():
    # Tangents not perpendicular to the normal are re-orthogonalised per fragment.
    a = cube_object()
    a.tangents = a.tangents.copy()
    a.tangents[:, :3] += 0.4 * a.normals
    b = cube_object()
    # Half sunk into the face of `a` that looks most toward the camera: each hides the other.
    b.positions = b.positions * 0.4 + 0.5 * (ROT @ np.array([0.0, 0.0, 1.0]))
    r = R.rasterize(CAM, [a, b])
    ids = set(np.unique(r.object_id).tolist())
    assert ids == {-1, 0, 1}
    m = r.object_id == 0
    np.testing.assert_allclose(np.sum(r.tangent[m, :3] * r.vertex_normal[m], axis=-1), 0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(r.tangent[m, :3], axis=-1), 1, atol=1e-6)
    assert np.all((r.prim_id[r.mask] >= 0) & (r.prim_id[r.mask] < 12))
    # Depth test: where both cubes cover a pixel the nearer one wins, whatever the draw order.
    ra, rb = R.rasterize(CAM, [a]), R.rasterize(CAM, [b])
    both = ra.mask & rb.mask
    assert both.sum() > 20
    nearer = np.where(rb.distance < ra.distance, 1, 0)
    np.testing.assert_array_equal(r.object_id[both], nearer[both])
    assert np.count_nonzero(nearer[both] == 1) > 10 and np.count_nonzero(nearer[both] == 0) > 10
    np.testing.assert_array_equal(R.rasterize(CAM, [b, a]).distance, r.distance)


def test_input_validation():
    obj = cube_object()
    with pytest.raises(ValueError, match="filter"):
        R.rasterize(
            CAM,
            [
                R.RasterObject(
                    obj.positions, obj.normals, obj.uvs, obj.tangents, obj.faces, filter="cubic"
                )
            ],
        )
    with pytest.raises(ValueError, match="tangents"):
        R.rasterize(
            CAM,
            [R.RasterObject(obj.positions, obj.normals, obj.uvs, obj.tangents[:, :3], obj.faces)],
        )
