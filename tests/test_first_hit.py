"""The analytic first hit (`nmcompare.rendering.polytope`) against Mitsuba's own Embree hit:
the same triangle, distance, barycentrics and surface interaction for rays from outside and inside,
on polytopes of 4 to 24 triangles at scales 1e-3 to 1e3; the plan takes it only where it is
allowed to; and the plan's images with it equal those with Embree sample for sample."""

from __future__ import annotations

import types

import numpy as np
import pytest
from conftest import DATA, TEXTURES, scene_dict
from polytopes import icosphere, prism, tetrahedron

from nmcompare.core.backend import load_mitsuba
from nmcompare.core.meshes import Mesh, cube, transform_matrix, transformed
from nmcompare.io.mesh_files import load_mesh_file
from nmcompare.rendering import polytope as first_hit
from nmcompare.rendering.convex_integrator import convex_integrator
from nmcompare.rendering.plan import make_plan
from nmcompare.scene.build import build_scene, mitsuba_mesh
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects

mi = load_mitsuba()
import drjit as dr  # noqa: E402  (after load_mitsuba: it picks the LLVM)

T_JUNCTION_CUBE = DATA / "meshes" / "mirrored_seam_cube.obj"


def t_junction_cube() -> Mesh:
    """Each face split in two down its middle, the neighbours' splits not matching."""
    return load_mesh_file(T_JUNCTION_CUBE, "test").mesh


def polytope_of(mesh: Mesh):
    return first_hit.polytope(mesh.positions.astype(np.float32), mesh.faces)


def test_polytope_of_the_cube():
    poly, why = polytope_of(cube())
    assert why == "a closed convex mesh" and poly.describe() == "6 face planes, 12 triangles"
    axes = sorted(map(tuple, np.vstack([-np.eye(3), np.eye(3)])))
    np.testing.assert_allclose(sorted(map(tuple, poly.normals)), axes, atol=1e-7)
    np.testing.assert_allclose(poly.offsets, 1.0)
    assert sorted(len(t) for t in poly.triangles) == [2] * 6
    # Each triangle's dual basis gives its own corners barycentrics (0,0), (1,0), (0,1).
    p = cube().corner_positions
    for f in range(12):
        b = np.einsum("ai,ki->ka", poly.duals[f], p[f] - poly.origins[f])
        np.testing.assert_allclose(b, [[0, 0], [1, 0], [0, 1]], atol=1e-12)


def test_polytope_accepts_t_junctions_and_refuses_what_it_cannot_do():
    poly, _ = polytope_of(t_junction_cube())
    assert poly.describe() == "6 face planes, 24 triangles"
    c = cube()
    open_box = Mesh(c.positions, c.normals, c.uvs, c.faces[:-2])  # one face missing
    assert polytope_of(open_box)[0] is None
    assert "not a closed surface" in polytope_of(open_box)[1]
    flipped = c.faces.copy()
    flipped[0] = flipped[0][::-1]  # one triangle wound the other way
    assert "not a closed surface" in polytope_of(Mesh(c.positions, c.normals, c.uvs, flipped))[1]
    assert polytope_of(icosphere(1))[1].startswith("80 triangles: more tests per ray")
    # 20 planes + 20 triangles = 40 tests: Embree is faster there (bench_plan --first-hit).
    assert polytope_of(icosphere(0))[1].startswith("20 planes + 20 triangles")


def random_rays(mesh: Mesh, count: int, seed: int):
    """(origins, unit directions): half from a sphere 3 radii out, aimed at points inside
    the bounding sphere; half from points inside the mesh (convex combinations of its
    corners) in random directions."""
    rng = np.random.default_rng(seed)
    centre = mesh.positions.mean(axis=0)
    radius = np.linalg.norm(mesh.positions - centre, axis=1).max()

    def sphere(n):
        v = rng.normal(size=(n, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    half = count // 2
    outside = centre + 3 * radius * sphere(half)
    aim = centre + radius * sphere(half) * rng.random((half, 1)) ** (1 / 3)
    weights = rng.dirichlet(np.ones(len(mesh.positions)), size=count - half)
    inside = weights @ mesh.positions
    origins = np.vstack([outside, inside])
    directions = np.vstack([aim - outside, sphere(count - half)])
    return origins, directions / np.linalg.norm(directions, axis=1, keepdims=True), radius


def lone_scene(mesh: Mesh):
    bsdf = mi.load_dict({"type": "diffuse"})
    shape = mitsuba_mesh(mi, types.SimpleNamespace(index=0, emission=None), bsdf, mesh)  # no glow
    return mi.load_dict({"type": "scene", "mesh": shape})


def as_numpy(v):
    return np.stack([np.array(c) for c in v], axis=-1)


MESHES = {
    "cube": cube,
    "tetrahedron": tetrahedron,
    "triangular prism": lambda: prism(3),
    "hexagonal prism": lambda: prism(6),
    "t-junction cube": t_junction_cube,
    "box, 1e-3, rotated": lambda: transformed(
        cube(), transform_matrix((1e-3, -2e-3, 5e-4), (10, 35, -20), 1e-3)
    ),
    "box, 1e3, rotated": lambda: transformed(
        cube(), transform_matrix((300.0, 0.0, -700.0), (-50, 5, 80), 1e3)
    ),
}


@pytest.mark.parametrize("name", list(MESHES))
def test_first_hit_equals_embree(name):
    mesh = MESHES[name]()
    poly, why = polytope_of(mesh)
    assert poly is not None, why
    scene = lone_scene(mesh)
    shape = scene.shapes()[0]
    origins, directions, _ = random_rays(mesh, 40_000, seed=len(name))
    reach = np.abs(origins).max()  # float32 rounding scales with the coordinates' size
    ray = mi.Ray3f(mi.Point3f(*origins.T.astype(np.float32)), mi.Vector3f(*directions.T))
    active = mi.Bool(True)
    embree = scene.ray_intersect(ray, mi.RayFlags.All, True, active)
    ours = first_hit.ray_intersect(mi, shape, poly, ray, active)
    e_valid, o_valid = np.array(embree.is_valid()), np.array(ours.is_valid())
    assert 0.2 < e_valid.mean() < 1.0  # rays that hit and rays that miss
    assert e_valid[len(e_valid) // 2 :].all()  # every ray from inside hits (a back face)
    assert np.sum(e_valid != o_valid) <= 2, f"{np.sum(e_valid != o_valid)} hit masks differ"
    both = e_valid & o_valid
    e_p, o_p = as_numpy(embree.p)[both], as_numpy(ours.p)[both]
    # float32 rounding: x = o + t d from 3 radii out, worst at grazing angles
    assert np.abs(e_p - o_p).max() <= 2e-5 * reach
    assert np.percentile(np.abs(e_p - o_p), 99) <= 1e-6 * reach
    e_t, o_t = np.array(embree.t)[both], np.array(ours.t)[both]
    assert np.abs(e_t - o_t).max() <= 2e-5 * reach
    # The same triangle, but for points on an edge two coplanar triangles share.
    same = np.array(embree.prim_index)[both] == np.array(ours.prim_index)[both]
    assert same.mean() > 0.9999
    np.testing.assert_allclose(as_numpy(ours.uv)[both], as_numpy(embree.uv)[both], atol=2e-5)
    for field in ("n", "sh_frame.n", "dp_du", "dp_dv"):
        get = lambda si, f=field: as_numpy(eval(f"si.{f}", {"si": si}))[both][same]  # noqa: E731
        scale = np.abs(get(embree)).max()
        np.testing.assert_allclose(get(ours), get(embree), atol=1e-5 * scale, err_msg=field)
    np.testing.assert_array_equal(np.array(ours.shape == embree.shape)[both], True)


def box_config(write_scene, transform=None, normal_map=True):
    obj = {
        "mesh": "cube",
        "albedo": str(TEXTURES / "cube_diffuse.png"),
        "tangents": "mikktspace",
    }
    if normal_map:
        obj["normal_map"] = str(TEXTURES / "cube_normal.png")
    if transform:
        obj["transform"] = transform
    lights = [
        {"type": "point", "position": [2.0, 3.0, 2.0], "intensity": [30.0, 30.0, 30.0]},
        {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
        {"type": "constant", "radiance": [0.05, 0.05, 0.05]},
    ]
    return load_config(write_scene(scene_dict(objects=[obj], lights=lights)))


@pytest.mark.parametrize(
    "transform",
    [None, {"translate": [0.2, -0.1, 0.3], "rotate": [20, 40, -10], "scale": [1.4, 0.3, 0.8]}],
)
def test_plan_images_with_the_analytic_hit_equal_embrees(write_scene, transform):
    """Every mode through the plan's integrator, the same sampler and seed, first hit by
    planes or by Embree: equal to 1e-4 of the image's peak (float32 rounding of the hit,
    times the normal map's gradient: measured up to 5.6e-5) but on a few edge pixels
    (where one sample lands on the other side of an edge)."""
    config = box_config(write_scene, transform)
    objects = prepare_objects(config)
    plan = make_plan(config, objects)
    assert plan.polytope is not None
    assert "first hit: analytic, 6 face planes, 12 triangles" in plan.lines()[3]
    for mode in config.scene.modes:
        images = []
        for poly in (plan.polytope, None):
            integrator = convex_integrator(mi, plan.closed_form.get(mode), poly)
            scene, _ = build_scene(mi, config, objects, mode, integrator=integrator, plan=plan)
            images.append(np.array(mi.render(scene, spp=4, seed=3))[..., :3])
        diff = np.abs(images[0] - images[1]).max(axis=-1)
        peak = images[1].max()
        assert peak > 0.1
        assert np.mean(diff > 1e-4 * peak) <= 0.005, f"{mode}: {np.mean(diff > 1e-4 * peak)}"
        assert diff.mean() <= 1e-4 * peak, mode


def test_plan_keeps_embree_where_the_planes_do_not_apply(write_scene):
    sphere_like = icosphere(1)
    lines = [f"v {x} {y} {z}" for x, y, z in sphere_like.positions]
    lines += [f"vt {u} {v}" for u, v in sphere_like.uvs]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in sphere_like.faces + 1]
    write_scene("\n".join(lines) + "\n", "sphere.obj")
    config = load_config(
        write_scene(scene_dict(objects=[{"mesh": "sphere.obj", "albedo": [0.5, 0.5, 0.5]}]))
    )
    plan = make_plan(config, prepare_objects(config))
    assert plan.integrator == "convex" and plan.polytope is None
    line = next(x for x in plan.lines() if x.startswith("first hit:"))
    assert line.startswith("first hit: Embree") and "80 triangles" in line
    # And the integrator with no polytope is Embree's: what every other test covers.
    assert "first hit embree" in str(plan)


def test_first_hit_misses_where_a_ray_only_grazes_or_points_away():
    """Rays parallel to a face outside it, pointing away, or stopping short (maxt) miss;
    a ray starting inside hits the face it leaves through, from behind."""
    mesh = cube()
    poly, _ = polytope_of(mesh)
    scene = lone_scene(mesh)
    o = np.array([[0, 1.5, 5], [0, 0, 5], [0, 0, 5], [0, 0, 0], [0, 0, 5]], np.float32)
    d = np.array([[0, 0, -1], [0, 0, 1], [0, 0, -1], [0, 0, 1], [0, 0, -1]], np.float32)
    ray = mi.Ray3f(mi.Point3f(*o.T), mi.Vector3f(*d.T))
    ray.maxt = mi.Float(np.array([1e9, 1e9, 1e9, 1e9, 3.5], np.float32))
    si = first_hit.ray_intersect(mi, scene.shapes()[0], poly, ray, mi.Bool(True))
    np.testing.assert_array_equal(np.array(si.is_valid()), [False, False, True, True, False])
    np.testing.assert_allclose(np.array(si.t)[2:4], [4.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(as_numpy(si.n)[3], [0, 0, 1], atol=1e-6)  # outward: seen from behind
    assert dr.width(si.t) == 5
