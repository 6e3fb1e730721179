"""The effect plan and the convex integrator: `auto` equals `full` within Monte Carlo error.

Noise-aware by the protocol of Mitsuba's render tests: a per-pixel z-test of the
difference of two means against its variance, Sidak-corrected over the pixels at a
significance of 0.01, passing when at least 99.75% of the pixels pass. The variances
come from K independent seeds per plan, so the test statistic is Student's t with K - 1
degrees of freedom (conservative for the sum of two variances). Images are tiny
(32x32) so each test takes seconds.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import DATA, TEXTURES, scene_dict
from scipy import stats
from test_radiance import (
    ALBEDO,
    CUBE_FACES,
    TILT,
    expected_radiance,
    face_interiors,
    tilted_scene,
)

from nmcompare import modes
from nmcompare.core.backend import load_mitsuba
from nmcompare.rendering.convex_integrator import convex_integrator
from nmcompare.rendering.plan import FULL_DEPTH, make_plan
from nmcompare.rendering.renderer import render
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects

mi = load_mitsuba()

SEEDS = 16
PASS_SHARE = 0.9975
PIXEL_CENTRE = {"type": "stratified", "sample_count": 1, "jitter": False}


def small(config, width=32, height=32):
    config.scene.camera.width, config.scene.camera.height = width, height
    return config


def per_seed(scene, spp: int, first_seed: int) -> np.ndarray:
    """(SEEDS, H, W) mean-of-RGB images from independent seeds."""
    out = []
    for seed in range(first_seed, first_seed + SEEDS):
        image = np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)
        out.append(image[..., :3].mean(axis=-1))
    return np.stack(out)


def z_test_share(a: np.ndarray, b: np.ndarray, significance: float = 0.01) -> float:
    """Share of pixels where the means of `a` and `b` (K seeds each) agree (Sidak)."""
    k = a.shape[0]
    diff = a.mean(axis=0) - b.mean(axis=0)
    var = (a.var(axis=0, ddof=1) + b.var(axis=0, ddof=1)) / k
    z = np.abs(diff) / np.sqrt(np.maximum(var, 1e-14))
    alpha = 1.0 - (1.0 - significance) ** (1.0 / diff.size)
    p = 2.0 * stats.t.sf(z, df=k - 1)
    return float((p > alpha).mean())


def plan_images(config, objects, mode, name, spp=4, integrator=None):
    plan = make_plan(config, objects, [mode], name)
    scene, _ = build_scene(mi, config, objects, mode, integrator=integrator, plan=plan)
    return per_seed(scene, spp, 0 if name == "auto" else 1000)


@pytest.mark.parametrize(
    ("path", "size"), [("scenes/cube.yaml", (32, 32)), ("scenes/mirrored.yaml", (40, 25))]
)
def test_auto_equals_full_within_noise(path, size):
    config = small(load_config(DATA / path), *size)
    objects = prepare_objects(config)
    for mode in modes.NAMES:
        auto = plan_images(config, objects, mode, "auto")
        full = plan_images(config, objects, mode, "full")
        share = z_test_share(auto, full)
        assert share >= PASS_SHARE, f"{path} {mode}: {share:.4f} of pixels pass"


def effects_scene(write_scene, kind: str):
    """A cube on a floor (shadow and interreflection) or two cubes, one shading the other."""
    cube = {"mesh": "cube", "albedo": [0.8, 0.8, 0.8], "normal_map": [0.6, 0.5, 0.9]}
    if kind == "floor":
        other = {
            "mesh": "cube",
            "albedo": [0.9, 0.9, 0.9],
            "transform": {"translate": [0, -1.1, 0], "scale": [4, 0.1, 4]},
        }
    else:
        other = {**cube, "transform": {"translate": [2.0, -1.0, 2.0], "scale": 0.5}}
    scene = scene_dict(
        objects=[cube, other],
        lights=[{"type": "point", "position": [-3.0, 2.0, -3.0], "intensity": [60, 60, 60]}],
        modes=["tbn"],
    )
    scene["camera"].update(origin=[4.0, 3.5, 5.5], width=32, height=32)
    return load_config(write_scene(scene))


@pytest.mark.parametrize("kind", ["floor", "two_cubes"])
def test_effects_get_full_transport_and_the_analytic_one_fails(write_scene, kind):
    config = effects_scene(write_scene, kind)
    objects = prepare_objects(config)
    plan = make_plan(config, objects)
    assert plan.integrator == "path" and plan.max_depth == FULL_DEPTH
    assert "2 objects" in plan.decisions[0].reason
    full = plan_images(config, objects, "tbn", "full")
    auto = plan_images(config, objects, "tbn", "auto")
    assert z_test_share(auto, full) >= PASS_SHARE
    forced = plan_images(config, objects, "tbn", "auto", integrator=convex_integrator(mi))
    share = z_test_share(forced, full)
    assert share < PASS_SHARE, f"analytic visibility on {kind} passed ({share:.4f})"


def decisions(plan) -> dict[str, str]:
    return {d.topic: f"{d.choice} ({d.reason})" for d in plan.decisions}


def test_plan_for_a_lone_convex_object(write_scene):
    config = load_config(write_scene(scene_dict()))
    plan = make_plan(config, prepare_objects(config))
    assert (plan.integrator, plan.max_depth, plan.sampler) == ("convex", 2, "ldsampler")
    text = decisions(plan)
    assert text["visibility"].startswith("analytic") and "one convex object" in text["visibility"]
    assert "1 delta light evaluated every sample" in text["lights"]
    assert "environment" not in text["lights"]


def test_plan_takes_the_environment_in_closed_form_or_by_mis(write_scene):
    lights = [{"type": "constant", "radiance": [0.2, 0.2, 0.2]}]
    modes_ = ["flat", "no_tangent", "mitsuba", "tbn", "microfacet"]
    config = load_config(write_scene(scene_dict(lights=lights, modes=modes_)))
    plan = make_plan(config, prepare_objects(config))
    assert plan.lights == (0,)
    assert plan.closed_form == {
        "flat": "lambert",
        "no_tangent": "lambert",
        "mitsuba": "normalmap_shadowed",
        "tbn": "lambert",
        "microfacet": "lambert",  # Lambertian about the surface, albedo rho_eff
    }
    text = decisions(plan)["environment"]
    assert text.startswith("constant, closed form for a Lambertian BSDF on a convex object")
    assert "by MIS" not in text
    scene = scene_dict(lights=lights, modes=modes_, mitsuba={"use_shadowing_function": False})
    no_shadow = load_config(write_scene(scene))
    assert make_plan(no_shadow, prepare_objects(no_shadow)).closed_form["mitsuba"] == "normalmap"
    # Without a normal map every mode is flat's diffuse: Lambertian, mitsuba included.
    plain = scene_dict(lights=lights, objects=[{"mesh": "cube", "albedo": [0.5, 0.5, 0.5]}])
    plain = load_config(write_scene(plain))
    assert set(make_plan(plain, prepare_objects(plain)).closed_form.values()) == {"lambert"}
    assert make_plan(config, prepare_objects(config), name="full").closed_form == {}


def test_plan_keeps_mis_for_mitsuba_on_smooth_normals(write_scene):
    """A convex mesh with interpolated normals: Mitsuba's normalmap bounds its lobe by the
    interpolated normal, not n_g, so its lune is not the closed form's."""
    from nmcompare.rendering import plan as plan_module

    config = load_config(write_scene(scene_dict(lights=[{"type": "constant"}])))
    objects = prepare_objects(config)
    mesh = objects[0].mesh
    assert plan_module._flat_normals(mesh)
    bent = mesh.normals + 0.1 * np.roll(mesh.normals, 1, axis=1)
    mesh.normals[:] = bent / np.linalg.norm(bent, axis=1, keepdims=True)
    assert not plan_module._flat_normals(mesh)
    plan = make_plan(config, objects)
    assert "mitsuba" not in plan.closed_form and plan.closed_form["tbn"] == "lambert"
    assert "mitsuba by MIS" in decisions(plan)["environment"]


def test_sampler_decision(write_scene):
    """ldsampler for the convex integrator at a power-of-4 spp; independent otherwise, for
    bench, and for Mitsuba's path."""
    config = load_config(write_scene(scene_dict()))
    objects = prepare_objects(config)
    assert make_plan(config, objects, spp=64).sampler == "ldsampler"
    plan = make_plan(config, objects, spp=32)
    assert plan.sampler == "independent"
    assert "32 spp is not a power of 4" in decisions(plan)["sampler"]
    assert make_plan(config, objects, command="bench").sampler == "independent"
    assert make_plan(config, objects, name="full").sampler == "independent"
    panel = load_config(DATA / "scenes/mirrored.yaml")
    assert make_plan(panel, prepare_objects(panel)).sampler == "independent"


@pytest.mark.parametrize("spp", [1, 2, 3, 4, 5, 8, 16, 32, 64, 100])
def test_the_planned_sampler_renders_the_spp_asked_for(write_scene, spp):
    """Whatever sampler the plan picks, Mitsuba takes `spp` samples per pixel from it
    (Mitsuba's ldsampler rounds 1 and 2 up to 4, and 8 up to 16): the spp recorded in the
    EXR is the spp rendered."""
    config = load_config(write_scene(scene_dict()))
    plan = make_plan(config, prepare_objects(config), spp=spp)
    sampler = mi.load_dict(plan.sampler_dict(spp))
    assert sampler.sample_count() == spp, plan.sampler


def test_lune_formula():
    """(1 / pi) * integral over H(n_g) of max(0, n_s . w) dw = (1 + n_s . n_g) / 2, n_s
    below the geometric horizon included: the quadrature to 1e-10 and, independently, a
    Monte Carlo estimate over uniform directions within 5 standard errors."""
    from nmcompare.rendering.convex_integrator import lune_factor

    c = np.linspace(-1.0, 1.0, 201)
    np.testing.assert_allclose(lune_factor(c), (1.0 + c) / 2.0, atol=1e-10)
    rng = np.random.default_rng(11)
    w = rng.normal(size=(1_000_000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    n_g = np.array([0.0, 0.0, 1.0])
    for theta in (0.0, 40.0, 89.0, 120.0, 170.0):
        t = np.radians(theta)
        n_s = np.array([np.sin(t), 0.0, np.cos(t)])
        f = (w @ n_g > 0) * np.maximum(w @ n_s, 0.0) * 4.0  # 4 pi / pi: uniform pdf
        assert abs(f.mean() - (1 + np.cos(t)) / 2) < 5 * f.std() / np.sqrt(len(f)) + 1e-12


def test_shadowed_lune_table_is_mitsubas_normalmap_integrated():
    """K(c) of Mitsuba's normalmap with its shadowing term equals Mitsuba's own
    `bsdf.eval` (albedo 1) integrated over the hemisphere by a midpoint rule, to 2e-4."""
    import drjit as dr

    from nmcompare.rendering.convex_integrator import TABLE_SIZE, lune_factor, lune_factor_table

    n = 1024  # midpoint rule in (cos theta, phi) over the hemisphere of n_g = z
    mu = (np.arange(n) + 0.5) / n
    phi = 2 * np.pi * (np.arange(2 * n) + 0.5) / (2 * n)
    mu, phi = (a.ravel() for a in np.meshgrid(mu, phi, indexing="ij"))
    sin = np.sqrt(1 - mu**2)
    wo = mi.Vector3f(*(np.stack([sin * np.cos(phi), sin * np.sin(phi), mu]).astype(np.float32)))
    table = lune_factor_table(True)
    for theta in (10.0, 35.0, 60.0, 80.0):
        t = np.radians(theta)
        n_local = np.array([np.sin(t), 0.0, np.cos(t)])
        bsdf = mi.load_dict(
            {
                "type": "normalmap",
                "normalmap": {"type": "rgb", "value": ((n_local + 1) / 2).tolist()},
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 1.0}},
            }
        )
        si = dr.zeros(mi.SurfaceInteraction3f, len(mu))
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        si.n, si.t = mi.Vector3f(0, 0, 1), 1.0
        si.wi = mi.Vector3f(0, 0, 1)
        si.dp_du = mi.Vector3f(1, 0, 0)
        value = np.array(bsdf.eval(mi.BSDFContext(), si, wo))[0]
        integral = value.mean() * 2 * np.pi  # d omega = d mu d phi
        expected = lune_factor(np.cos(t), shadowing=True)[0]
        assert abs(integral - expected) < 2e-4, (theta, integral, expected)
        x = (np.cos(t) + 1) / 2 * (TABLE_SIZE - 1)
        assert abs(np.interp(x, np.arange(TABLE_SIZE), table) - expected) < 1e-6
        assert expected < (1 + np.cos(t)) / 2 - 1e-3  # the shadowing term removes energy


def env_only_config(write_scene, mode, normal_map):
    scene = scene_dict(
        objects=[
            {"mesh": "cube", "albedo": str(TEXTURES / "cube_diffuse.png"), "normal_map": normal_map}
        ],
        lights=[{"type": "constant", "radiance": [1.0, 1.0, 1.0]}],
        modes=[mode],
    )
    scene["camera"].update(width=32, height=32)
    return load_config(write_scene(scene))


def closed_and_mis(config, mode, closed_form=None):
    """(closed-form images, MIS images) of the convex integrator, SEEDS seeds each, 4 spp."""
    objects = prepare_objects(config)
    plan = make_plan(config, objects, [mode])

    def images(form, first_seed):
        integrator = convex_integrator(mi, form)
        scene, _ = build_scene(mi, config, objects, mode, integrator=integrator, plan=plan)
        return per_seed(scene, 4, first_seed)

    return images(closed_form or plan.closed_form[mode], 0), images(None, 1000)


@pytest.mark.parametrize("mode", ["flat", "no_tangent", "mitsuba", "tbn"])
def test_closed_form_environment_equals_mis_within_noise(write_scene, mode):
    """The environment alone (radiance 1) and the lab's maps: the closed form against the
    same integrator's MIS estimate, per-pixel z-test."""
    config = env_only_config(write_scene, mode, str(TEXTURES / "cube_normal.png"))
    closed, mis = closed_and_mis(config, mode)
    assert 0.05 < closed.mean() < 0.95
    share = z_test_share(closed, mis)
    assert share >= PASS_SHARE, f"{mode}: {share:.4f} of pixels pass"


def test_closed_form_z_test_has_teeth(write_scene):
    """A 60-degree tilt under `mitsuba`: its shadowed closed form passes against MIS, the
    Lambert form (the shadowing term ignored) fails."""
    from nmcompare.checks.furnace import tilt_texel

    config = env_only_config(write_scene, "mitsuba", tilt_texel(60.0))
    closed, mis = closed_and_mis(config, "mitsuba")
    assert z_test_share(closed, mis) >= PASS_SHARE
    wrong, _ = closed_and_mis(config, "mitsuba", "lambert")
    share = z_test_share(wrong, mis)
    assert share < PASS_SHARE, f"the Lambert form on mitsuba passed ({share:.4f})"


def test_plan_drops_lights_nothing_visible_receives(write_scene):
    lights = [
        {"type": "directional", "direction": [-1.0, -1.0, -0.5]},  # lights +x, +y, +z
        {"type": "directional", "direction": [0.0, 1.0, 0.0]},  # only the -y face: unseen
        {"type": "point", "position": [0.0, -3.0, 0.0], "intensity": [50, 50, 50]},  # -y only
        {"type": "point", "position": [2.0, 3.0, 2.0], "intensity": [0.0, 0.0, 0.0]},
        {"type": "constant", "radiance": [0.0, 0.0, 0.0]},
    ]
    config = load_config(write_scene(scene_dict(lights=lights, modes=["tbn"])))
    objects = prepare_objects(config)
    plan = make_plan(config, objects)
    assert plan.lights == (0,)
    assert plan.dropped == {
        1: "shines only on faces the camera cannot see",
        2: "shines only on faces the camera cannot see",
        3: "zero power",
        4: "zero power",
    }
    assert "light 2 (point) dropped" in decisions(plan)["lights"]
    # Dropping them changes nothing: the same integrator with every light gives the same image.
    scene, _ = build_scene(mi, config, objects, "tbn", sampler=PIXEL_CENTRE, plan=plan)
    same = convex_integrator(mi, plan.closed_form["tbn"], plan.polytope)
    every, _ = build_scene(mi, config, objects, "tbn", integrator=same, sampler=PIXEL_CENTRE)
    dropped = np.array(mi.render(scene, spp=1))
    kept = np.array(mi.render(every, spp=1))
    assert kept.max() > 0.05
    np.testing.assert_array_equal(dropped, kept)
    # A light on a visible face is not dropped.
    lights[2]["position"] = [0.0, 0.0, 3.0]
    config = load_config(write_scene(scene_dict(lights=lights, modes=["tbn"])))
    assert make_plan(config, prepare_objects(config)).lights == (0, 2)


def test_identical_modes_are_rendered_once(write_scene):
    scene = scene_dict(objects=[{"mesh": "cube", "albedo": str(TEXTURES / "cube_diffuse.png")}])
    config = small(load_config(write_scene(scene)), 16, 16)
    objects = prepare_objects(config)
    plan = make_plan(config, objects)
    assert plan.same_as == {"no_tangent": "flat", "mitsuba": "flat", "tbn": "flat"}
    assert "no_tangent same as flat" in decisions(plan)["modes"]
    result = render(config, spp=1, objects=objects)
    assert result.modes["tbn"].same_as == "flat" and result.modes["tbn"].seconds == 0.0
    np.testing.assert_array_equal(result.modes["tbn"].radiance, result.modes["flat"].radiance)
    # Any normal map: every mode is rendered, even a subset without flat.
    with_map = load_config(write_scene(scene_dict()))
    assert make_plan(with_map, prepare_objects(with_map)).same_as == {}
    assert make_plan(config, objects, ["tbn", "mitsuba"]).same_as == {"mitsuba": "tbn"}
    assert make_plan(config, objects, name="full").same_as == {}


def test_plan_visibility_and_depth_decisions(write_scene):
    panel = load_config(DATA / "scenes/mirrored.yaml")
    plan = make_plan(panel, prepare_objects(panel))
    assert plan.integrator == "path" and "not convex" in plan.decisions[0].reason
    scene = scene_dict()
    scene["render"]["max_depth"] = 1
    config = load_config(write_scene(scene))
    assert make_plan(config, prepare_objects(config)).integrator == "path"
    scene["render"]["max_depth"] = 5
    config = load_config(write_scene(scene))
    plan = make_plan(config, prepare_objects(config))
    assert plan.integrator == "convex" and "every later bounce escapes" in decisions(plan)["depth"]
    full = make_plan(config, prepare_objects(config), name="full")
    assert (full.integrator, full.max_depth, full.sampler) == ("path", 8, "independent")
    assert decisions(make_plan(config, prepare_objects(config), command="bench"))[
        "outputs"
    ].startswith("radiance (")


def shading_normal(mode: str, face: int) -> np.ndarray:
    """World shading normal of test_radiance's tilted texel on a cube face (as there)."""
    _, n, t = CUBE_FACES[face]
    n, t = np.array(n, float), np.array(t, float)
    m = TILT / np.linalg.norm(TILT)
    return m if mode == "no_tangent" else t * m[0] + np.cross(n, t) * m[1] + n * m[2]


@pytest.mark.parametrize("shadowing", [False, True])
def test_convex_integrator_reproduces_analytic_radiance(write_scene, shadowing):
    """One sample at each pixel centre, both ways to shade: delta lights alone give the
    closed form to 1e-5; with a constant environment the closed forms add L a K(n_s . n_g)
    (K = (1 + c) / 2, or the shadowed lune for mitsuba), to 1e-5 as well."""
    from nmcompare.rendering.convex_integrator import lune_factor

    config = tilted_scene(write_scene, shadowing)
    result = render(config, spp=1)  # for the face masks and first-hit positions
    objects = result.objects
    interiors = face_interiors(result)
    assert sorted(interiors) == [0, 2, 4]
    env = 0.3
    with_env = load_config(write_scene(lit_scene_dict(config, env), "env.yaml"))
    plan = make_plan(config, objects)
    assert plan.polytope is not None
    for mode in config.scene.modes:
        cases = ((None, config), (plan.closed_form[mode], config), ("env", with_env))
        for (form, cfg), hit in itertools.product(cases, (None, plan.polytope)):
            closed = plan.closed_form[mode] if form == "env" else form
            integrator = convex_integrator(mi, closed, hit)  # first hit: Embree or planes
            scene, _ = build_scene(
                mi, cfg, objects, mode, integrator=integrator, sampler=PIXEL_CENTRE
            )
            image = np.array(mi.render(scene, spp=1))[..., :3]
            for face, mask in interiors.items():
                expected = expected_radiance(mode, face, shadowing)
                if form == "env":
                    c = shading_normal(mode, face) @ np.array(CUBE_FACES[face][1], float)
                    k = lune_factor(c, shadowing and mode == "mitsuba")[0]
                    expected = expected + env * ALBEDO * k
                scale = ALBEDO / np.pi * 2.0
                err = np.abs(image[mask] - expected).max(axis=0) / scale
                what = f"{mode} {form} face {CUBE_FACES[face][0]}, planes {hit is not None}"
                assert err.max() <= 1e-5, f"{what}: {err.max():.2e}"


def lit_scene_dict(config, env: float) -> str:
    """The config's scene text with a constant environment of radiance `env` added."""
    import yaml

    scene = yaml.safe_load(config.text)
    scene["lights"].append({"type": "constant", "radiance": [env] * 3})
    return yaml.safe_dump(scene)


def test_convex_integrator_point_light_per_pixel(write_scene):
    """A point light: L = albedo / pi * I cos / d^2 at each pixel centre's hit, to 1e-5."""
    position, intensity = np.array([2.0, 3.0, 2.5]), 30.0
    scene = scene_dict(
        objects=[{"mesh": "cube", "albedo": ALBEDO.tolist()}],
        lights=[{"type": "point", "position": position.tolist(), "intensity": [intensity] * 3}],
        modes=["flat"],
    )
    config = load_config(write_scene(scene))
    result = render(config, spp=1)
    hit = result.first_hit
    to_light = position - hit.position
    d2 = np.sum(to_light**2, axis=-1)
    cos = np.sum(hit.geo_normal * to_light, axis=-1) / np.sqrt(d2)
    expected = ALBEDO / np.pi * intensity * (np.maximum(cos, 0) / d2)[..., None]
    inner = face_interiors(result)
    mask = np.any(list(inner.values()), axis=0)
    assert mask.sum() > 500
    peak = expected[mask].max()
    polytope = make_plan(config, result.objects).polytope
    assert polytope is not None
    for hit in (None, polytope):  # Embree's first hit, then the planes'
        integrator = convex_integrator(mi, None, hit)
        scene, _ = build_scene(
            mi, config, result.objects, "flat", integrator=integrator, sampler=PIXEL_CENTRE
        )
        image = np.array(mi.render(scene, spp=1))[..., :3]
        assert np.abs(image[mask] - expected[mask]).max() <= 1e-5 * peak


def test_cli_plan_prints_each_decision(write_scene, capsys):
    from nmcompare.cli import main

    lights = [
        {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
        {"type": "directional", "direction": [0.0, 1.0, 0.0]},
        {"type": "constant", "radiance": [0.1, 0.1, 0.1]},
    ]
    path = write_scene(scene_dict(lights=lights))
    assert main(["plan", str(path)]) == 0
    out = capsys.readouterr().out
    for topic in ("visibility: analytic", "depth:", "lights:", "modes:", "outputs:", "sampler:"):
        assert topic in out, out
    assert "light 1 (directional) dropped: shines only on faces the camera cannot see" in out
    assert main(["plan", str(path), "--plan", "full"]) == 0
    assert "depth: 8 (plan full" in capsys.readouterr().out
    assert main(["plan", str(path), "--modes", "bogus"]) == 2


@pytest.mark.parametrize("name", ["auto", "full"])
def test_render_records_the_plan_in_the_exr(write_scene, tmp_path, name):
    from nmcompare.cli import main
    from nmcompare.io import exr

    scene = scene_dict(modes=["flat", "tbn"])
    scene["camera"].update(width=16, height=16)
    out = tmp_path / "out"
    assert main(["render", str(write_scene(scene)), "--out", str(out), "--plan", name]) == 0
    _, meta = exr.read_layers(out / "test.exr")
    integrator = "convex" if name == "auto" else "path"
    assert meta["plan"].startswith(f"{name}: integrator {integrator}, max_depth ")
    assert meta["max_depth"] == (2 if name == "auto" else 8)


def test_hit_masked_texture_looks_up_under_the_hit_mask():
    """The modes' textures: the inner bitmap's values on every hit lane, whatever mask the
    caller passes (so the lookups of several BSDF calls are one), nothing on a miss."""
    import drjit as dr

    from nmcompare.modes.base import texture

    texels = np.random.default_rng(3).random((4, 8, 3)).astype(np.float32)
    wrapped = texture(mi, texels, "bilinear")
    inner = wrapped.inner
    si = dr.zeros(mi.SurfaceInteraction3f, 6)
    si.uv = mi.Point2f([0.1, 0.3, 0.5, 0.7, 0.9, 0.2], [0.2, 0.4, 0.6, 0.8, 0.1, 0.5])
    si.t = mi.Float([1.0, 2.0, 3.0, 4.0, dr.inf, dr.inf])
    caller_mask = mi.Bool([True, False, True, False, True, False])
    got = np.array(wrapped.eval(si, caller_mask))
    want = np.array(inner.eval(si, True))
    np.testing.assert_allclose(got[:, :4], want[:, :4], rtol=1e-6)
    assert np.all(got[:, :4] > 0) and np.all(got[:, 4:] == 0)
    assert texture(mi, texels[:1, :1], "bilinear") is not None  # 1x1: a constant, unwrapped


def test_tbn_tangent_interpolant_matches_eval_attribute():
    """The tbn shader's per-triangle affine (T, sign) equals Mitsuba's barycentric
    interpolation (`Mesh.eval_attribute_3` / `_1`) at random hits of a random mesh whose
    tangents vary over every triangle."""
    import drjit as dr

    from nmcompare.modes.tbn import SIGN_ATTRIBUTE, TANGENT_ATTRIBUTE, bsdf_class

    rng = np.random.default_rng(7)
    positions = rng.normal(size=(30, 3)) + np.array([0.0, 0.0, 5.0])
    faces = np.array([rng.choice(30, 3, replace=False) for _ in range(10)])
    mesh = mi.Mesh("m", 30, 10)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(positions.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params.update()
    tangents = rng.normal(size=(30, 3)).astype(np.float32)
    signs = rng.choice([-1.0, 1.0], size=30).astype(np.float32)
    mesh.add_attribute(TANGENT_ATTRIBUTE, 3, mi.Float(tangents.ravel()))
    mesh.add_attribute(SIGN_ATTRIBUTE, 1, mi.Float(signs))
    bsdf = bsdf_class(mi.variant())(
        mi.load_dict({"type": "diffuse"}), mi.load_dict({"type": "uniform", "value": 0.5})
    )
    bsdf.bind(mesh)
    prim = rng.integers(0, 10, 200)
    b = rng.dirichlet([1, 1, 1], 200)
    corners = positions[faces[prim]]
    points = np.einsum("ik,ikj->ij", b, corners)
    si = dr.zeros(mi.SurfaceInteraction3f, 200)
    si.p = mi.Point3f(*points.T.astype(np.float32))
    si.prim_index = mi.UInt32(prim.astype(np.uint32))
    si.uv = mi.Point2f(*b[:, 1:].T.astype(np.float32))  # eval_attribute reads barycentrics here
    si.shape = mi.ShapePtr(mesh)
    t, sign = bsdf.interpolated_tangent(si, True)
    want_t = np.array(mesh.eval_attribute_3(TANGENT_ATTRIBUTE, si)).T
    want_sign = np.array(mesh.eval_attribute_1(SIGN_ATTRIBUTE, si))
    np.testing.assert_allclose(np.array(t).T, want_t, atol=2e-5)
    np.testing.assert_allclose(np.array(sign), want_sign, atol=2e-5)
    assert np.abs(want_t - want_t[:1]).max() > 0.5  # the tangents do vary
    assert bsdf.tangent_constant is None
    # Corners of each triangle sharing one tangent and sign: one gather, the same values.
    per_face = rng.normal(size=(10, 3)).astype(np.float32)
    positions = positions[faces].reshape(-1, 3)  # unshared corners
    flat = mi.Mesh("f", 30, 10)
    params = mi.traverse(flat)
    params["vertex_positions"] = mi.Float(positions.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(np.arange(30, dtype=np.uint32))
    params.update()
    flat.add_attribute(TANGENT_ATTRIBUTE, 3, mi.Float(np.repeat(per_face, 3, axis=0).ravel()))
    flat.add_attribute(SIGN_ATTRIBUTE, 1, mi.Float(np.repeat(signs[:10], 3)))
    bsdf.bind(flat)
    assert bsdf.tangent_constant is not None
    si.p = mi.Point3f(*np.einsum("ik,ikj->ij", b, positions.reshape(10, 3, 3)[prim]).T)
    t, sign = bsdf.interpolated_tangent(si, True)
    np.testing.assert_array_equal(np.array(t).T, per_face[prim])
    np.testing.assert_array_equal(np.array(sign), signs[:10][prim])
