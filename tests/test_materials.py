"""An asset's own materials (`nmcompare.modes.material`): glTF's metallic-roughness model
through Mitsuba's `principled`, emission as an area light, OBJ's .mtl, the YAML keys, and
the effect plan for glossy and emitting objects.

Renders are tiny (32x32 or 40x40) and noise is measured from independent seeds.
"""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import drjit as dr
import numpy as np
import pytest
from asset_files import write_box
from conftest import scene_dict
from PIL import Image
from test_asset import sphere_obj
from test_plan import PASS_SHARE, PIXEL_CENTRE, SEEDS, per_seed, plan_images, small, z_test_share

from nmcompare.assets.asset import AssetOptions, config_for_asset
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.io.materials import read_parts
from nmcompare.rendering.convex_integrator import convex_integrator
from nmcompare.rendering.plan import make_plan
from nmcompare.scene.build import build_scene, shading_for
from nmcompare.scene.config import load_config, parse_config
from nmcompare.scene.prepare import prepare_objects

mi = load_mitsuba()


def srgb_to_linear(code: int) -> float:
    """The sRGB transfer function (IEC 61966-2-1), written out independently of nmcompare."""
    c = code / 255.0
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def png(path: Path, rgb, size: int = 4) -> Path:
    Image.fromarray(np.full((size, size, 3), rgb, np.uint8)).save(path)
    return path


# --------------------------------------------------------------------- the metallic sphere

BASE_CODES = (230, 180, 90)  # sRGB codes of the base colour texture
ENV = 0.8
MIN_COS = 0.8
FRESNEL_BOUND = (1.0 - MIN_COS) ** 5  # 3.2e-4: Schlick's (1 - F0)(1 - cos)^5 at most this
GGX_BOUND = 1e-5


def uv_sphere_obj(path: Path, rings: int = 48, segments: int = 96) -> Path:
    """`test_asset.sphere_obj` with a texture coordinate per vertex (u the azimuth, v the
    polar angle: what a constant texture needs)."""
    sphere_obj(path, rings, segments)
    lines = path.read_text().splitlines()
    v = np.array([[float(x) for x in line.split()[1:]] for line in lines if line[:2] == "v "])
    u = (np.arctan2(v[:, 2], v[:, 0]) / (2 * np.pi)) % 1.0
    t = np.arccos(np.clip(v[:, 1], -1, 1)) / np.pi
    faces = [line for line in lines if line.startswith("f ")]
    out = [line for line in lines if line[:2] == "v "]
    out += [f"vt {a:.6f} {b:.6f}" for a, b in zip(u, t, strict=True)]
    out += ["f " + " ".join(f"{i}/{i}" for i in line.split()[1:]) for line in faces]
    path.write_text("\n".join(out) + "\n")
    return path


def metal_sphere_config(write_scene, tmp_path):
    uv_sphere_obj(tmp_path / "sphere.obj")
    scene = scene_dict(
        camera={"origin": [0, 0, 4], "target": [0, 0, 0], "fov": 35, "width": 40, "height": 40},
        objects=[
            {
                "mesh": "sphere.obj",
                "material": "principled",
                "albedo": str(png(tmp_path / "base.png", BASE_CODES)),
                "metallic": 1.0,
                "roughness": 0.05,
                "tangents": "vertex",
            }
        ],
        lights=[{"type": "constant", "radiance": [ENV] * 3}],
        modes=["flat"],
    )
    return load_config(write_scene(scene))


def facing_cosine(config) -> np.ndarray:
    """(H, W) cos of the angle between the view ray and the exact unit sphere's normal at
    each pixel centre (NaN off the sphere), from the camera's own geometry."""
    cam = config.scene.camera
    h, w = cam.height, cam.width
    half = np.tan(np.radians(cam.fov) / 2)
    x = ((np.arange(w) + 0.5) / w * 2 - 1) * half
    y = (1 - (np.arange(h) + 0.5) / h * 2) * half * h / w
    d = np.stack(np.broadcast_arrays(x[None, :], y[:, None], -np.ones((h, 1))), -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.asarray(cam.origin, float)
    b = d @ o
    disc = b * b - (o @ o - 1.0)
    t = -b - np.sqrt(np.where(disc > 0, disc, np.nan))
    n = o + t[..., None] * d
    return -np.einsum("hwk,hwk->hw", n, d)


@pytest.mark.parametrize("plan", ["auto", "full"])
def test_metal_sphere_reflects_the_environment_times_the_base_colour(write_scene, tmp_path, plan):
    """metallic 1, roughness 0.05 under a constant environment L: radiance = L x F, F the
    Fresnel of a conductor with F0 = base colour (glTF: Schlick). Where the view meets the
    normal within cos >= 0.8 the expected value is L x base colour up to

    - Fresnel: (1 - F0)(1 - cos)^5 <= (0.2)^5 = 3.2e-4 (relative);
    - the GGX lobe's energy loss at alpha = 0.05^2: Smith's masking-shadowing removes
      Lambda ~ alpha^2 tan^2(theta) / 4 per direction, below 1e-6 at 37 degrees: bounded
      by 1e-5;
    - noise: 4 standard errors of the region's mean over SEEDS independent seeds.

    The base colour is an sRGB texture, so its decoding is checked too (the expected value
    uses the sRGB curve written out here). Both plans: auto (convex integrator, MIS) and
    full (Mitsuba's path)."""
    config = metal_sphere_config(write_scene, tmp_path)
    objects = prepare_objects(config)
    p = make_plan(config, objects, ["flat"], plan)
    assert p.integrator == ("convex" if plan == "auto" else "path")
    scene, _ = build_scene(mi, config, objects, "flat", plan=p)
    images = np.stack(
        [np.array(mi.render(scene, spp=8, seed=s))[..., :3] for s in range(SEEDS)]
    ).astype(np.float64)
    region = facing_cosine(config) >= MIN_COS
    assert region.sum() >= 80
    per_seed_mean = images[:, region].mean(axis=1)  # (SEEDS, 3)
    mean = per_seed_mean.mean(axis=0)
    se = per_seed_mean.std(axis=0, ddof=1) / np.sqrt(SEEDS)
    expected = ENV * np.array([srgb_to_linear(c) for c in BASE_CODES])
    tolerance = expected * (FRESNEL_BOUND + GGX_BOUND) + 4 * se
    assert np.all(np.abs(mean - expected) <= tolerance), (mean, expected, tolerance, se)
    # Toward the rim Fresnel brightens the reflection toward L (the test region is not all).
    rim = (facing_cosine(config) < 0.4) & (facing_cosine(config) > 0.1)
    assert np.all(images[:, rim].mean(axis=(0, 1)) > expected * 1.05)


# --------------------------------------------------------- the BSDF against glTF's definition


def local_directions(n: int, seed: int):
    """n pairs of directions in the upper hemisphere (local frame, z = normal)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        v = rng.normal(size=(n, 3))
        v[:, 2] = np.abs(v[:, 2]) + 0.05
        out.append(v / np.linalg.norm(v, axis=1, keepdims=True))
    return out


def bsdf_eval(bsdf, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """Mitsuba's `bsdf.eval` (which includes the cosine of wo) at local directions."""
    si = dr.zeros(mi.SurfaceInteraction3f, len(wi))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.n = mi.Vector3f(0, 0, 1)
    si.t = 1.0  # a valid hit: textures look up under the hit mask
    si.uv = mi.Point2f(0.3, 0.6)
    si.wi = mi.Vector3f(*wi.T.astype(np.float32))
    value = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*wo.T.astype(np.float32)))
    return np.array(value, dtype=np.float64).T


def gltf_metal_brdf(base: np.ndarray, roughness: float, wi, wo) -> np.ndarray:
    """glTF 2.0 appendix B for metallic 1: conductor_fresnel(f0 = base, V x D) with
    alpha = roughness^2, D = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2), separable Smith
    V = G1(l) G1(v) / (4 |n.l| |n.v|), G1(w) = 2 n.w / (n.w + sqrt(alpha^2 + (1 - alpha^2)
    (n.w)^2)), Schlick F = f0 + (1 - f0)(1 - |v.h|)^5; times n.l (as Mitsuba's eval)."""
    a2 = roughness**4
    h = wi + wo
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    nh, vh = h[:, 2], np.abs(np.einsum("ij,ij->i", wi, h))
    d = a2 / (np.pi * (nh**2 * (a2 - 1) + 1) ** 2)

    def g1(c):
        return 2 * c / (c + np.sqrt(a2 + (1 - a2) * c**2))

    v = g1(wi[:, 2]) * g1(wo[:, 2]) / (4 * wi[:, 2] * wo[:, 2])
    f = base[None, :] + (1 - base[None, :]) * ((1 - vh) ** 5)[:, None]
    return f * (v * d * wo[:, 2])[:, None]


@pytest.mark.parametrize("roughness", [0.3, 0.6])
def test_principled_metal_is_gltfs_brdf(write_scene, roughness):
    """Our principled object with metallic 1 evaluates glTF's metal BRDF (roughness
    squared to alpha, Schlick from the base colour) to float precision; with alpha =
    roughness instead (a wrong convention) it would not."""
    base = np.array([0.9, 0.6, 0.3])
    obj = {"mesh": "cube", "material": "principled", "albedo": base.tolist(), "metallic": 1.0}
    config = load_config(write_scene(scene_dict(objects=[{**obj, "roughness": roughness}])))
    bsdf = shading_for(mi, config, prepare_objects(config)[0], "flat").bsdf
    wi, wo = local_directions(4096, 1)
    ours = bsdf_eval(bsdf, wi, wo)
    expected = gltf_metal_brdf(base, roughness, wi, wo)
    keep = expected.max(axis=1) > 1e-3
    np.testing.assert_allclose(ours[keep], expected[keep], rtol=2e-3, atol=1e-6)
    wrong = gltf_metal_brdf(base, roughness**0.5, wi, wo)
    assert np.max(np.abs(wrong[keep] - ours[keep]) / ours[keep]) > 0.1


def test_specular_half_is_gltfs_dielectric_f0(write_scene):
    """A black dielectric (metallic 0) at roughness 0.05, seen head-on, reflects F0: glTF's
    0.04 with the default specular 0.5 (estimated from 2^18 BSDF samples)."""
    obj = {"mesh": "cube", "material": "principled", "albedo": [0, 0, 0], "roughness": 0.05}
    config = load_config(write_scene(scene_dict(objects=[obj])))
    bsdf = shading_for(mi, config, prepare_objects(config)[0], "flat").bsdf
    n = 1 << 18
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.sh_frame, si.n, si.t = mi.Frame3f(mi.Vector3f(0, 0, 1)), mi.Vector3f(0, 0, 1), 1.0
    si.wi = mi.Vector3f(0, 0, 1)
    rng = mi.PCG32(n)
    sample2 = mi.Point2f(rng.next_float32(), rng.next_float32())
    _, weight = bsdf.sample(mi.BSDFContext(), si, rng.next_float32(), sample2)
    albedo = np.array(weight, np.float64).mean(axis=1)
    np.testing.assert_allclose(albedo, 0.04, atol=2e-4)


# ------------------------------------------------- metallic and roughness from G and B


def gltf_with_material(path: Path, tmp_path: Path, pbr: dict, extra: dict | None = None):
    """`asset_files.write_box` as a .gltf whose material gets the `pbr` keys (textures as
    {"png": RGB}) and the `extra` top-level material keys, images as data: URIs."""
    write_box(tmp_path / "box.gltf")
    doc = json.loads((tmp_path / "box.gltf").read_text())
    material = doc["materials"][0]

    def image(rgb) -> dict:
        buffer = io.BytesIO()
        Image.fromarray(np.full((8, 8, 3), rgb, np.uint8)).save(buffer, "PNG")
        uri = "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()
        doc["images"].append({"uri": uri})
        doc["textures"].append({"source": len(doc["images"]) - 1})
        return {"index": len(doc["textures"]) - 1}

    for holder, keys in ((material["pbrMetallicRoughness"], pbr), (material, extra or {})):
        for key, value in keys.items():
            holder[key] = (
                image(value["png"]) if isinstance(value, dict) and "png" in value else value
            )
    path.write_text(json.dumps(doc))
    return path


MR_CODES = (200, 64, 230)  # R is a decoy; G roughness, B metallic


def test_metallic_and_roughness_are_read_from_b_and_g(tmp_path):
    """A metallicRoughnessTexture with different R, G and B and factors 0.5 / 0.8: the
    asset's principled BSDF equals Mitsuba's `principled` with roughness = 0.8 G and
    metallic = 0.5 B, and differs from the readings of R for roughness or G for metallic."""
    path = gltf_with_material(
        tmp_path / "mr.gltf",
        tmp_path,
        {
            "metallicFactor": 0.5,
            "roughnessFactor": 0.8,
            "metallicRoughnessTexture": {"png": MR_CODES},
        },
    )
    config = config_for_asset(path)
    obj = prepare_objects(config)[0]
    r, g, b = (c / 255 for c in MR_CODES)
    np.testing.assert_allclose(obj.roughness, 0.8 * g, rtol=1e-6)
    np.testing.assert_allclose(obj.metallic, 0.5 * b, rtol=1e-6)
    ours = bsdf_eval(shading_for(mi, config, obj, "flat").bsdf, *local_directions(2048, 2))
    base = list(np.array(obj.albedo).reshape(-1, 3)[0])

    def reference(roughness, metallic):
        bsdf = mi.load_dict(
            {
                "type": "principled",
                "base_color": {"type": "rgb", "value": base},
                "roughness": roughness,
                "metallic": metallic,
            }
        )
        return bsdf_eval(bsdf, *local_directions(2048, 2))

    np.testing.assert_allclose(ours, reference(0.8 * g, 0.5 * b), rtol=1e-4, atol=1e-7)
    for wrong in (reference(0.8 * r, 0.5 * b), reference(0.8 * g, 0.5 * g)):
        assert np.max(np.abs(wrong - ours)) > 0.05 * np.max(ours)


def test_a_grey_channel_image_and_numbers(write_scene, tmp_path):
    """A YAML object: roughness from a grey PNG's one channel, metallic a number."""
    grey = tmp_path / "grey.png"
    Image.fromarray(np.full((4, 4), 51, np.uint8)).save(grey)
    obj = {"mesh": "cube", "material": "principled", "roughness": str(grey), "metallic": 0.25}
    config = load_config(write_scene(scene_dict(objects=[obj])))
    prepared = prepare_objects(config)[0]
    assert prepared.roughness.shape == (4, 4, 1) and prepared.metallic.shape == (1, 1, 1)
    np.testing.assert_allclose(prepared.roughness, 0.2, rtol=1e-6)
    assert float(prepared.metallic[0, 0, 0]) == 0.25


# ----------------------------------------------------------------------------- emission


def test_emission_is_the_radiance_of_the_surface(write_scene, tmp_path):
    """A black emitting cube with no light: every pixel centre on it sees its emission (an
    sRGB texture times emission_factor), under both plans, to float precision."""
    codes, factor = (200, 120, 40), [2.0, 1.0, 0.5]
    obj = {
        "mesh": "cube",
        "albedo": [0, 0, 0],
        "emission": str(png(tmp_path / "glow.png", codes)),
        "emission_factor": factor,
    }
    config = small(load_config(write_scene(scene_dict(objects=[obj], lights=[], modes=["tbn"]))))
    objects = prepare_objects(config)
    expected = np.array([srgb_to_linear(c) for c in codes]) * factor
    for name in ("auto", "full"):
        p = make_plan(config, objects, ["tbn"], name)
        scene, _ = build_scene(mi, config, objects, "tbn", sampler=PIXEL_CENTRE, plan=p)
        image = np.array(mi.render(scene, spp=1))[..., :3]  # a pixel's centre hits or not
        on = image.max(axis=-1) > 0
        assert on.sum() > 200
        np.testing.assert_allclose(image[on], np.broadcast_to(expected, image[on].shape), rtol=1e-5)
    decisions = {d.topic: d for d in make_plan(config, objects).decisions}
    assert decisions["emission"].choice == "object 0: an area light on the mesh"


# ------------------------------------------------------------------ the plan agrees with full

PLAN_OBJECTS = {
    "principled": {"material": "principled", "metallic": 0.0, "roughness": 0.35},
    "metallic": {"material": "principled", "metallic": 1.0, "roughness": 0.25},
    "emissive": {
        "material": "principled",
        "metallic": 0.4,
        "roughness": 0.5,
        "emission": [0.3, 0.2, 0.1],
    },
}


def plan_config(write_scene, kind: str):
    cube = {
        "mesh": "cube",
        "albedo": [0.7, 0.5, 0.3],
        "normal_map": [0.6, 0.45, 0.9],
        **PLAN_OBJECTS[kind],
    }
    lights = [
        {"type": "directional", "direction": [-0.5, -1.0, -0.3], "irradiance": [2.0, 2.0, 2.0]},
        {"type": "point", "position": [3.0, 1.0, 3.5], "intensity": [6.0, 6.0, 6.0]},
        {"type": "constant", "radiance": [0.3, 0.3, 0.3]},
    ]
    return small(load_config(write_scene(scene_dict(objects=[cube], lights=lights))))


@pytest.mark.parametrize("kind", list(PLAN_OBJECTS))
@pytest.mark.parametrize("mode", ["flat", "mitsuba", "tbn"])
def test_auto_equals_full_for_glossy_and_emitting_objects(write_scene, kind, mode):
    """A principled, a metallic and an emissive cube (a tilted normal map, two delta lights
    and an environment): the auto plan (convex integrator: delta lights through bsdf.eval,
    the environment by MIS, emission at the hit) agrees with Mitsuba's path at depth 8 by
    the Sidak-corrected per-pixel z-test of tests/test_plan.py."""
    config = plan_config(write_scene, kind)
    objects = prepare_objects(config)
    plan = make_plan(config, objects, [mode])
    assert plan.integrator == "convex" and mode not in plan.closed_form
    auto = plan_images(config, objects, mode, "auto")
    full = plan_images(config, objects, mode, "full")
    share = z_test_share(auto, full)
    assert share >= PASS_SHARE, f"{kind} {mode}: {share:.4f} of pixels pass"


def test_the_lambert_closed_form_on_a_glossy_object_fails_the_z_test(write_scene):
    """The test above has teeth: the Lambertian closed form forced on the metallic cube
    (what the plan must not do) is rejected against full."""
    config = plan_config(write_scene, "metallic")
    objects = prepare_objects(config)
    full = plan_images(config, objects, "tbn", "full")
    plan = make_plan(config, objects, ["tbn"])
    forced, _ = build_scene(
        mi, config, objects, "tbn", integrator=convex_integrator(mi, "lambert"), plan=plan
    )
    share = z_test_share(per_seed(forced, 4, 0), full)
    assert share < PASS_SHARE, f"the Lambert form on a metal passed ({share:.4f})"


def test_plan_says_why_a_principled_object_gets_mis(write_scene):
    config = plan_config(write_scene, "metallic")
    plan = make_plan(config, prepare_objects(config))
    environment = {d.topic: d for d in plan.decisions}["environment"]
    assert environment.choice == "by MIS of the BSDF and the environment"
    assert "tbn: a principled material is glossy" in environment.reason
    assert plan.closed_form == {}


# ---------------------------------------------------- the diffuse material keeps today's look


def test_material_diffuse_renders_as_before(write_scene, tmp_path):
    """An asset with --material diffuse gets the scene a mesh file got before (no material
    keys), and an explicit `material: diffuse` renders bit-identically to none."""
    path = gltf_with_material(
        tmp_path / "m.gltf", tmp_path, {"metallicFactor": 1.0}, {"emissiveFactor": [1, 1, 1]}
    )
    diffuse = config_for_asset(path, AssetOptions(material="diffuse")).scene.objects[0]
    assert diffuse.material == "diffuse" and diffuse.emission is None
    assert diffuse.metallic is None and diffuse.roughness is None
    own = config_for_asset(path).scene.objects[0]
    assert (own.material, own.metallic, own.roughness, own.emission) == (
        "principled",
        1.0,
        1.0,
        (1.0, 1.0, 1.0),
    )
    images = []
    for extra in ({}, {"material": "diffuse"}):
        obj = {"mesh": "cube", "albedo": [0.6, 0.5, 0.4], "normal_map": [0.6, 0.5, 0.9], **extra}
        config = small(load_config(write_scene(scene_dict(objects=[obj], modes=["tbn"]))))
        scene, _ = build_scene(mi, config, prepare_objects(config), "tbn")
        images.append(np.array(mi.render(scene, spp=4, seed=3)))
    np.testing.assert_array_equal(images[0], images[1])


# ---------------------------------------------------------------- reading the materials


def test_gltf_material_fields(tmp_path):
    path = gltf_with_material(
        tmp_path / "e.gltf",
        tmp_path,
        {"metallicFactor": 0.2, "roughnessFactor": 0.7},
        {
            "emissiveFactor": [0.5, 0.25, 1.0],
            "emissiveTexture": {"png": (255, 255, 255)},
            "occlusionTexture": {"png": (128, 128, 128)},
            "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 4.0}},
        },
    )
    (part,) = read_parts(path, "e.gltf")
    assert (part.metallic, part.roughness, part.metallic_texture) == (0.2, 0.7, False)
    assert part.emission == (2.0, 1.0, 4.0) and part.emission_texture
    assert part.occlusion_texture and part.specular == 0.5
    obj = config_for_asset(path).scene.objects[0]
    assert obj.emission == "material" and tuple(obj.emission_factor) == (2.0, 1.0, 4.0)
    prepared = prepare_objects(config_for_asset(path))[0]
    np.testing.assert_allclose(prepared.emission[0, 0], [2.0, 1.0, 4.0], rtol=1e-6)


@pytest.mark.parametrize(
    ("pbr", "extra", "message"),
    [
        (
            {"metallicFactor": 1.5},
            {},
            r"pbrMetallicRoughness\.metallicFactor is 1\.5, outside 0\.\.1",
        ),
        ({"roughnessFactor": "rough"}, {}, r"roughnessFactor is a string \('rough'\)"),
        ({}, {"emissiveFactor": [1, 1]}, "emissiveFactor has 2 numbers, not 3"),
        (
            {},
            {"extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": -1}}},
            "emissiveStrength is -1",
        ),
    ],
)
def test_gltf_material_errors_are_one_sentence(tmp_path, pbr, extra, message):
    path = gltf_with_material(tmp_path / "bad.gltf", tmp_path, pbr, extra)
    with pytest.raises(UserError, match=message) as err:
        config_for_asset(path)
    assert str(err.value).count(". ") == 0 and str(err.value).endswith(".")


def test_a_texture_on_another_uv_set_is_refused_but_diffuse_renders(tmp_path):
    path = gltf_with_material(
        tmp_path / "uv.gltf", tmp_path, {"metallicRoughnessTexture": {"png": MR_CODES}}
    )
    doc = json.loads(path.read_text())
    doc["materials"][0]["pbrMetallicRoughness"]["metallicRoughnessTexture"]["texCoord"] = 1
    path.write_text(json.dumps(doc))
    with pytest.raises(UserError, match="TEXCOORD_1 while the part's UVs are TEXCOORD_0"):
        prepare_objects(config_for_asset(path))
    assert prepare_objects(config_for_asset(path, AssetOptions(material="diffuse")))


def test_obj_mtl_mapping(tmp_path):
    """Kd, Ns (Blender's inverse: roughness 1 - sqrt(Ns / 1000)), Ks -> specular, Pm, Ke;
    the PBR extension's Pr wins over Ns; map_Pr alone multiplies a Pr of 1."""
    png(tmp_path / "rough.png", (0, 102, 0))
    (tmp_path / "m.mtl").write_text(
        "newmtl a\nKd 0.5 0.4 0.3\nNs 250\nKs 0.3 0.3 0.3\nPm 0.7\nKe 1 2 3\n"
        "newmtl b\nNs 250\nPr 0.9\n"
        "newmtl c\nmap_Pr rough.png\n"
    )
    (tmp_path / "m.obj").write_text(
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
        "usemtl a\nf 1/1 2/2 3/3\nusemtl b\nf 1/1 2/2 3/3\nusemtl c\nf 1/1 2/2 3/3\n"
    )
    a, b, c = read_parts(tmp_path / "m.obj", "m.obj")
    assert a.roughness == pytest.approx(0.5) and a.specular == pytest.approx(0.3)
    assert (a.metallic, a.emission, a.emission_texture) == (0.7, (1.0, 2.0, 3.0), False)
    assert b.roughness == 0.9 and b.metallic == 0.0 and b.specular == 0.5
    assert c.roughness == 1.0 and c.roughness_texture and not c.metallic_texture
    config = config_for_asset(tmp_path / "m.obj")
    objects = config.scene.objects
    assert objects[0].specular == pytest.approx(0.3) and objects[0].emission == (1.0, 2.0, 3.0)
    assert objects[2].roughness == "material"
    prepared = prepare_objects(config)
    np.testing.assert_allclose(prepared[2].roughness, 0.4, rtol=1e-6)  # G of the map
    (tmp_path / "m.mtl").write_text("newmtl a\nPm 2\n")
    with pytest.raises(UserError, match=r"m\.mtl line 2: Pm needs 1 number\(s\) in 0\.\.1"):
        read_parts(tmp_path / "m.obj", "m.obj")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"metallic": 0.5}, "'metallic' is a parameter of the principled material"),
        ({"material": "glossy"}, "use 'diffuse' or 'principled'"),
        ({"material": "principled", "roughness": 1.5}, "less than or equal to 1"),
        ({"emission": [1.0, -1.0, 0.0]}, "greater than or equal to 0"),
        ({"material": "principled", "metallic": "material"}, "the built-in cube has none"),
    ],
)
def test_yaml_material_keys_refuse_bad_values(extra, message):
    text = json.dumps({"objects": [{"mesh": "cube", **extra}]})
    with pytest.raises(UserError, match=message) as err:
        parse_config(text, "scene.yaml")
    assert "scene.yaml" in str(err.value).split(": ")[0]


def test_weighted_emitter_sampling_agrees_with_uniform_and_is_less_noisy(write_scene):
    """Two principled cubes (one glowing) under a key, a fill and an environment: Mitsuba's
    path with the plan's emitter-sampling weights (by irradiance) agrees with the full
    plan's uniform choice by the z-test, and its summed per-pixel variance is lower."""
    cube = {"mesh": "cube", "albedo": [0.7, 0.5, 0.3], **PLAN_OBJECTS["principled"]}
    other = {
        **cube,
        "emission": [0.4, 0.4, 0.2],
        "transform": {"translate": [1.6, -0.6, 1.2], "scale": 0.5},
    }
    lights = [
        {"type": "directional", "direction": [0.6, -0.65, -0.45], "irradiance": [4.0] * 3},
        {"type": "directional", "direction": [-0.6, 0.65, 0.45], "irradiance": [0.3] * 3},
        {"type": "constant", "radiance": [0.1, 0.1, 0.1]},
    ]
    scene = scene_dict(objects=[cube, other], lights=lights, modes=["tbn"])
    config = small(load_config(write_scene(scene)))
    objects = prepare_objects(config)
    plan = make_plan(config, objects, ["tbn"])
    assert plan.integrator == "path" and set(plan.weights) == {0, 1, 2, "object_1"}
    assert plan.weights[0] > 10 * plan.weights[1]
    text = {d.topic: d for d in plan.decisions}["lights"].choice
    assert "emitter sampling by irradiance (light 0 0." in text and "object 1 0." in text
    auto = plan_images(config, objects, "tbn", "auto")
    full = plan_images(config, objects, "tbn", "full")
    assert z_test_share(auto, full) >= PASS_SHARE
    assert auto.var(axis=0).sum() < 0.7 * full.var(axis=0).sum()


def test_cli_plan_prints_the_material_and_emission_decisions(write_scene, capsys):
    from nmcompare.cli import main

    obj = {"mesh": "cube", **PLAN_OBJECTS["emissive"]}
    path = write_scene(scene_dict(objects=[obj], lights=[{"type": "constant"}]))
    assert main(["plan", str(path)]) == 0
    out = capsys.readouterr().out
    assert "material: principled (object 0) (glossy: delta lights through bsdf.eval" in out
    assert "emission: object 0: an area light on the mesh (added at the camera ray's hit" in out
    assert "environment: by MIS of the BSDF and the environment (flat: a principled" in out
