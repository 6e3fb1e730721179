"""Mode `microfacet` in whole renders: `--plan auto` and `--plan full` agree, and a point
light gives the closed form per pixel (`nmcompare.modes.microfacet`)."""

from __future__ import annotations

import numpy as np
from conftest import TEXTURES, scene_dict
from scipy import stats
from test_plan import PIXEL_CENTRE, SEEDS, per_seed
from test_radiance import face_interiors

from nmcompare.core.backend import load_mitsuba
from nmcompare.rendering.plan import make_plan
from nmcompare.rendering.renderer import mode_normals, render
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects

mi = load_mitsuba()

POINT = {"type": "point", "position": [2.0, 3.0, 2.5], "intensity": [30.0, 30.0, 30.0]}
ENVIRONMENT = {"type": "constant", "radiance": [0.3, 0.3, 0.3]}
ALBEDO = [0.6, 0.5, 0.4]


def lab_cube(write_scene, albedo, lights, size=48):
    scene = scene_dict(
        objects=[
            {"mesh": "cube", "albedo": albedo, "normal_map": str(TEXTURES / "cube_normal.png")}
        ],
        lights=lights,
        modes=["microfacet"],
    )
    scene["camera"].update(width=size, height=size)
    return load_config(write_scene(scene))


def face_means(images, masks):
    """(seeds, faces) mean radiance over each face's interior."""
    return np.stack([images[:, m].mean(axis=1) for m in masks.values()], axis=1)


def test_auto_and_full_agree_on_face_means(write_scene):
    """Point light plus constant environment on the lab's cube (its albedo and brick map):
    the convex integrator (delta light through eval, environment by MIS) and Mitsuba's
    path agree on each face's mean, by a z-test (Student's t, SEEDS - 1 degrees of
    freedom) Sidak-corrected over the faces at 0.01."""
    config = lab_cube(write_scene, str(TEXTURES / "cube_diffuse.png"), [POINT, ENVIRONMENT])
    objects = prepare_objects(config)
    images = {}
    for name, first_seed in (("auto", 0), ("full", 1000)):
        plan = make_plan(config, objects, ["microfacet"], name)
        assert plan.integrator == ("convex" if name == "auto" else "path")
        scene, _ = build_scene(mi, config, objects, "microfacet", plan=plan)
        images[name] = per_seed(scene, 4, first_seed)
    masks = face_interiors(render(config, modes=["flat"], spp=1, objects=objects))
    assert len(masks) == 3
    auto, full = face_means(images["auto"], masks), face_means(images["full"], masks)
    diff = auto.mean(0) - full.mean(0)
    se = np.sqrt((auto.var(0, ddof=1) + full.var(0, ddof=1)) / SEEDS)
    p = 2.0 * stats.t.sf(np.abs(diff) / se, SEEDS - 1)
    alpha = 1.0 - (1.0 - 0.01) ** (1.0 / len(masks))
    assert (p > alpha).all(), (auto.mean(0), full.mean(0), se, p)
    assert (se < 0.02 * auto.mean(0)).all()  # the test resolves a 2% bias


def test_point_light_is_the_closed_form_per_pixel(write_scene):
    """One sample at each pixel centre under --plan auto: a point light alone gives
    rho_eff / pi * I cos / d^2, rho_eff = rho c / (1 - rho (1 - c)) with c the cosine of
    the mapped normal (after the grazing guard) to the face's, to 1e-5 of the peak."""
    config = lab_cube(write_scene, ALBEDO, [POINT])
    objects = prepare_objects(config)
    hit, normals = mode_normals(config, objects, ["microfacet"])
    c = np.clip(np.sum(normals["microfacet"]["mapped_normal"] * hit.geo_normal, -1), 0.05, 1.0)
    assert c.min() < 0.9  # the brick map's bevels
    rho = np.asarray(ALBEDO)
    rho_eff = rho * c[..., None] / (1.0 - rho * (1.0 - c[..., None]))
    to_light = np.asarray(POINT["position"]) - hit.position
    d2 = np.sum(to_light**2, axis=-1)
    cos = np.maximum(np.sum(hit.geo_normal * to_light, axis=-1), 0.0) / np.sqrt(d2)
    expected = rho_eff / np.pi * 30.0 * (cos / d2)[..., None]
    plan = make_plan(config, objects, ["microfacet"])
    scene, _ = build_scene(mi, config, objects, "microfacet", sampler=PIXEL_CENTRE, plan=plan)
    image = np.array(mi.render(scene, spp=1))[..., :3]
    inner = face_interiors(render(config, modes=["flat"], spp=1, objects=objects))
    mask = np.any(list(inner.values()), axis=0)
    peak = expected[mask].max()
    err = np.abs(image[mask] - expected[mask]).max()
    assert err <= 1e-5 * peak, err / peak
