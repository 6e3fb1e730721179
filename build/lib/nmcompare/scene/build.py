"""Mitsuba scenes from prepared objects: the sensor, the emitters, each object's mesh with
its tangent attributes and its mode's BSDF (`build_scene`), and the depth rule.

Everything here needs Mitsuba (`mi` is passed in); `nmcompare.scene.prepare` makes the
objects without it, and its output feeds both the path tracer and the OpenGL reference.
"""

from __future__ import annotations

import numpy as np

from nmcompare import modes as modes_registry
from nmcompare.core.conventions import uv_to_mitsuba
from nmcompare.modes import Shading
from nmcompare.modes.tbn import SIGN_ATTRIBUTE, TANGENT_ATTRIBUTE
from nmcompare.modes.texture import rgb_dict
from nmcompare.scene.config import SceneConfig
from nmcompare.scene.prepare import PreparedObject

DIRECT_ONLY_DEPTH = 2  # camera ray + one bounce to the lights
GENERAL_DEPTH = 8


def plan_max_depth(config: SceneConfig, objects: list[PreparedObject]) -> int:
    """`render.max_depth: auto`: a lone convex object sees no other surface, so direct
    light is exact (depth 2); anything else gets `GENERAL_DEPTH` bounces."""
    depth = config.scene.render.max_depth
    if depth != "auto":
        return int(depth)
    return DIRECT_ONLY_DEPTH if len(objects) == 1 and objects[0].convex else GENERAL_DEPTH


def look_at_dict(camera) -> dict:
    return {"origin": list(camera.origin), "target": list(camera.target), "up": list(camera.up)}


def sensor_dict(mi, config: SceneConfig, sampler: dict | None = None) -> dict:
    cam = config.scene.camera
    near, far = cam.clip_planes()
    return {
        "type": "perspective",
        "fov": cam.fov,
        "fov_axis": "x",
        "near_clip": near,
        "far_clip": far,
        "to_world": mi.ScalarTransform4f().look_at(**look_at_dict(cam)),
        "film": {
            "type": "hdrfilm",
            "width": cam.width,
            "height": cam.height,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
        },
        "sampler": sampler or {"type": "independent", "sample_count": config.scene.render.spp},
    }


def emitter_dicts(config: SceneConfig, keep=None) -> dict:
    """Mitsuba emitters of the config's lights (only the indices in `keep`, if given)."""
    out = {}
    for i, light in enumerate(config.scene.lights):
        if keep is not None and i not in keep:
            continue
        if light.type == "point":
            d = {"position": list(light.position), "intensity": rgb_dict(light.intensity)}
        elif light.type == "directional":
            d = {"direction": list(light.direction), "irradiance": rgb_dict(light.irradiance)}
        else:
            d = {"radiance": rgb_dict(light.radiance)}
        out[f"light_{i}_{light.type}"] = {"type": light.type, **d}
    return out


def shading_for(mi, config: SceneConfig, obj: PreparedObject, mode: str) -> Shading:
    """The BSDF an object gets in a shading mode (see `nmcompare.modes`), with its
    first-hit normal function. Without a normal map every mode that uses one is `flat`."""
    entry = modes_registry.get(mode)
    if entry.uses_normal_map and obj.normal_map is None:
        entry = modes_registry.get("flat")
    return entry.shading(mi, config, obj)


def mitsuba_mesh(mi, obj: PreparedObject, bsdf, mesh=None):
    """A Mitsuba mesh with our positions, normals, Mitsuba-convention UVs and tangents;
    given `mesh` (a mode's own geometry, `relief.ReliefMesh`), that mesh without tangents."""
    own = mesh is None
    mesh = obj.mesh if own else mesh
    props = mi.Properties()
    props["bsdf"] = bsdf
    m = mi.Mesh(
        f"object_{obj.index}",
        len(mesh.positions),
        len(mesh.faces),
        props=props,
        has_vertex_normals=True,
        has_vertex_texcoords=True,
    )
    params = mi.traverse(m)
    params["vertex_positions"] = mi.Float(mesh.positions.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(mesh.normals.astype(np.float32).ravel())
    params["vertex_texcoords"] = mi.Float(uv_to_mitsuba(mesh.uvs).astype(np.float32).ravel())
    params["faces"] = mi.UInt32(mesh.faces.astype(np.uint32).ravel())
    params.update()
    if not own:
        return m
    m.add_attribute(TANGENT_ATTRIBUTE, 3, mi.Float(obj.tangents[:, :3].ravel()))
    m.add_attribute(SIGN_ATTRIBUTE, 1, mi.Float(obj.tangents[:, 3].copy()))
    return m


def build_scene(
    mi,
    config: SceneConfig,
    objects: list[PreparedObject],
    mode: str,
    integrator: dict | None = None,
    sampler: dict | None = None,
    plan=None,
):
    """The Mitsuba scene of one shading mode (everything but the BSDFs is shared) and
    each object's `(shape, Shading)`, in object order.

    With an effect plan (`nmcompare.rendering.plan.Plan`) its integrator, sampler and lights are
    used unless `integrator` / `sampler` are given; without one, Mitsuba's `path` at
    `plan_max_depth` with every light.
    """
    lights = None
    if plan is not None:
        integrator = integrator or plan.integrator_dict(mi, mode)
        sampler = sampler or plan.sampler_dict(config.scene.render.spp)
        lights = plan.lights
    scene = {
        "type": "scene",
        "integrator": integrator or {"type": "path", "max_depth": plan_max_depth(config, objects)},
        "sensor": sensor_dict(mi, config, sampler),
        **emitter_dicts(config, lights),
    }
    parts = []
    entry = modes_registry.get(mode)
    for obj in objects:
        shading = shading_for(mi, config, obj, mode)
        geometry = entry.geometry(config, obj) if entry.geometry else None
        shape = mitsuba_mesh(mi, obj, shading.bsdf, geometry)
        shading.bind(shape)
        scene[f"object_{obj.index}"] = shape
        parts.append((shape, shading))
    if hasattr(scene["integrator"], "bind"):  # the convex integrator's closed forms
        scene["integrator"].bind(parts)
    return mi.load_dict(scene, optimize=False), parts
