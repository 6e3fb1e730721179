"""The material under every mode: Mitsuba's `diffuse` (the lab's look) or a glTF
metallic-roughness material through Mitsuba's `principled` BSDF, and an object's emission
as an area light on its mesh.

Every mode wraps the BSDF made here (`nested_bsdf`): `flat` uses it as is, the normal-
mapping modes evaluate it in their shading frame, `displaced` on the relief.

`material: diffuse` (a scene's default; `--material diffuse` for a mesh file)
    Mitsuba's `diffuse` with the albedo: Lambertian, what the effect plan's closed forms and
    the white furnace assume.

`material: principled` (a mesh file's default) maps glTF 2.0's metallic-roughness model
(spec section 3.9.2 and appendix B) onto Mitsuba 3.9.1's `principled` (a Disney BSDF,
src/bsdfs/principled.cpp):

- baseColorFactor x baseColorTexture (sRGB, decoded to linear) -> `base_color`: the
  object's albedo texels;
- roughnessFactor x metallicRoughnessTexture **G** (linear) -> `roughness`, the same
  number: Mitsuba squares it, alpha = max(roughness^2, 0.001), as glTF's alpha = roughness^2;
- metallicFactor x metallicRoughnessTexture **B** (linear) -> `metallic`, the same number;
- glTF's dielectric F0 = 0.04 (ior 1.5) -> `specular` 0.5: Mitsuba's
  eta = 2 / (1 - sqrt(0.08 x 0.5)) - 1 = 1.5, whose F0 is 0.04;
- occlusionTexture R with its strength -> not applied (below);
- emissiveFactor x emissiveTexture (sRGB) x KHR_materials_emissive_strength -> an `area`
  emitter on the mesh whose `radiance` is that texture (below).

What agrees and what does not (read in the sources, checked in tests/test_materials.py):

- A metal (metallic 1) is glTF's exactly: Fresnel = Schlick from F0 = base colour,
  F = F0 + (1 - F0)(1 - v.h)^5, times GGX D with separable Smith G over
  4 |n.l| |n.v|, the same alpha, no diffuse lobe.
- A dielectric (metallic 0) differs in two ways. glTF's specular lobe uses Schlick with
  F0 0.04 and its diffuse is Lambert (base colour / pi) weighted by (1 - F); Mitsuba's uses
  the exact dielectric Fresnel of eta 1.5 (equal at normal incidence, within 0.02 of
  Schlick's up to 80 degrees, 0.036 at 85) and Burley's diffuse, (1 - F_i/2)(1 - F_o/2)
  plus a retro-reflection term that grows with roughness. Their directional albedos
  (`benchmarks/bench_materials.py --mapping`) differ by +0.004 to +0.06 at normal
  incidence (base colour 0.2 to 0.8, roughness 0.1 to 1), by up to +0.27 at 80 degrees
  on a rough bright surface (Burley's retro-reflection) and -0.11 on a smooth one
  (glTF's Schlick mix exceeds 1 there: 1.16).
- In between, both blend linearly by metallic.
- Not mapped: alpha (alphaMode, baseColor alpha), doubleSided (Mitsuba's surfaces are
  one-sided: the back of an open mesh is black, as in every mode), and the KHR_materials_*
  extensions other than emissive_strength (clearcoat, transmission, sheen, specular, ior,
  ...), which the model above cannot express.

Occlusion: glTF's occlusionTexture says how much *ambient* (indirect) light a point
receives, a value baked by tracing the model. A path tracer computes that occlusion
itself, from the geometry it renders: multiplying by the map would count the model's
cavities twice. What the map holds beyond the mesh is the occlusion of the relief the
normal map stands for; this tool renders that relief as geometry in the `displaced` mode
and compares it with the normal-mapping modes, which by definition lack it, so darkening
them with a baked map would hide the very difference under study. The map is therefore
read from the file's material (`PartMaterial.occlusion_texture`, so a page can say it is
there) and not applied, as Blender's Cycles does with glTF occlusion.

Emission: an `area` emitter on the object's mesh whose radiance is the emission texels
(sRGB images linearised, times `emission_factor`: glTF's emissiveFactor times
emissiveStrength), one-sided like the surface. A camera ray that hits the mesh sees it;
the effect plan adds it at the first hit (`convex_integrator`), Mitsuba's `path` by
emitter sampling and at hits.
"""

from __future__ import annotations

import weakref

import numpy as np

from nmcompare.modes.texture import classes, texture, texture_dict

DEFAULT_ROUGHNESS, DEFAULT_METALLIC, DEFAULT_SPECULAR = 0.5, 0.0, 0.5
"""A principled object's values where a scene leaves its keys unset: Mitsuba's own
defaults (a mesh file's material states its own: glTF's are metallic 1, roughness 1)."""
SPECULAR_F0 = 0.08
"""Mitsuba's `specular` s gives a dielectric reflectance at normal incidence of 0.08 s
(eta = 2 / (1 - sqrt(0.08 s)) - 1), so glTF's 0.04 is specular 0.5."""

_SCALARS = weakref.WeakValueDictionary()
"""(variant, id(texels), filter) -> one-channel bitmap, while a scene holds it."""


def scalar_texture(mi, texels: np.ndarray, filter_type: str):
    """A float parameter of `principled`: a number for a 1x1 array (Mitsuba then skips a
    lobe whose weight is the constant 0: `metallic` 0 costs nothing), else a one-channel
    raw bitmap, shared by the objects whose arrays are one (`scene.prepare.SharedInputs`)."""
    if texels.shape[:2] == (1, 1):
        return float(texels.reshape(-1)[0])
    key = (mi.variant(), id(texels), filter_type)
    made = _SCALARS.get(key)
    if made is None:
        bitmap = mi.load_dict(
            {
                "type": "bitmap",
                "data": mi.TensorXf(np.ascontiguousarray(texels, dtype=np.float32)),
                "raw": True,
                "filter_type": filter_type,
                "wrap_mode": "repeat",
            }
        )
        # Looked up under the hit mask, as the albedo (`modes.texture`): principled's
        # sample, eval and pdf then share one lookup.
        made = classes(mi.variant()).HitMaskedTexture(bitmap)
        try:  # an id is reused once its array is freed: forget it then
            weakref.finalize(texels, _SCALARS.pop, key, None)
        except TypeError:
            return made
        _SCALARS[key] = made
    return made


def principled_dict(mi, obj) -> dict:
    """Mitsuba's `principled` of a prepared object (the table in the module docstring)."""
    specular = obj.config.specular
    return {
        "type": "principled",
        "base_color": texture(mi, obj.albedo, obj.filter),
        "roughness": scalar_texture(mi, obj.roughness, obj.filter),
        "metallic": scalar_texture(mi, obj.metallic, obj.filter),
        "specular": DEFAULT_SPECULAR if specular is None else float(specular),
    }


def nested_bsdf(mi, obj):
    """The material under every mode (see the module docstring)."""
    if obj.config.material == "principled":
        return mi.load_dict(principled_dict(mi, obj))
    return mi.load_dict({"type": "diffuse", "reflectance": texture(mi, obj.albedo, obj.filter)})


def emitter(mi, obj, sampling_weight: float | None = None):
    """The object's emission as an `area` emitter for its mesh, or None; `sampling_weight`:
    its share in Mitsuba's choice of an emitter (the effect plan's)."""
    if obj.emission is None:
        return None
    d = {"type": "area", "radiance": texture_dict(mi, obj.emission, obj.filter)}
    if sampling_weight is not None:
        d["sampling_weight"] = float(sampling_weight)
    return mi.load_dict(d)


def is_lambertian(obj) -> bool:
    """Its BSDF is Mitsuba's `diffuse` (the effect plan's closed forms need that)."""
    return obj.config.material == "diffuse"
