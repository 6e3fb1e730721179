"""Mitsuba scenes from prepared objects: the sensor, the emitters, each object's mesh with
its tangent attributes and its mode's BSDF (`build_scene`), and the depth rule.

Everything here needs Mitsuba (`mi` is passed in); `nmcompare.scene.prepare` makes the
objects without it, and its output feeds both the path tracer and the OpenGL reference.
"""

from __future__ import annotations

import functools

import numpy as np

from nmcompare import modes as modes_registry
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import uv_to_mitsuba
from nmcompare.modes import Shading, material
from nmcompare.modes.tbn import SIGN_ATTRIBUTE, TANGENT_ATTRIBUTE
from nmcompare.modes.texture import rgb_dict
from nmcompare.scene.config import SceneConfig
from nmcompare.scene.groups import group_objects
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


def emitter_dicts(config: SceneConfig, keep=None, weights=None) -> dict:
    """Mitsuba emitters of the config's lights (only the indices in `keep`, if given), with
    the emitter-sampling weights of an effect plan (`Plan.weights`), if given."""
    out = {}
    weights = weights or {}
    for i, light in enumerate(config.scene.lights):
        if keep is not None and i not in keep:
            continue
        if light.type == "point":
            d = {"position": list(light.position), "intensity": rgb_dict(light.intensity)}
        elif light.type == "directional":
            d = {"direction": list(light.direction), "irradiance": rgb_dict(light.irradiance)}
        else:
            d = {"radiance": rgb_dict(light.radiance)}
        if i in weights:
            d["sampling_weight"] = float(weights[i])
        out[f"light_{i}_{light.type}"] = {"type": light.type, **d}
    return out


def shading_for(mi, config: SceneConfig, obj: PreparedObject, mode: str) -> Shading:
    """The BSDF an object gets in a shading mode (see `nmcompare.modes`), with its
    first-hit normal function. Without a normal map every mode that uses one is `flat`."""
    entry = modes_registry.get(mode)
    if entry.uses_normal_map and obj.normal_map is None:
        entry = modes_registry.get("flat")
    return entry.shading(mi, config, obj)


def mitsuba_mesh(mi, obj: PreparedObject, bsdf, mesh=None, emitter_weight=None):
    """A Mitsuba mesh with our positions, normals, Mitsuba-convention UVs and tangents, and
    the object's emission as its area emitter (`modes.material.emitter`); given `mesh` (a
    mode's own geometry, `relief.ReliefMesh`), that mesh without tangents."""
    own = mesh is None
    mesh = obj.mesh if own else mesh
    props = mi.Properties()
    props["bsdf"] = bsdf
    glow = material.emitter(mi, obj, emitter_weight)  # on whichever mesh is rendered
    if glow is not None:
        props["emitter"] = glow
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
    lights, weights = None, {}
    if plan is not None:
        weights = plan.weights
        integrator = integrator or plan.integrator_dict(mi, mode)
        sampler = sampler or plan.sampler_dict(config.scene.render.spp)
        lights = plan.lights
    scene = {
        "type": "scene",
        "integrator": integrator or {"type": "path", "max_depth": plan_max_depth(config, objects)},
        "sensor": sensor_dict(mi, config, sampler),
        **emitter_dicts(config, lights, weights),
    }
    parts = []
    entry = modes_registry.get(mode)
    for obj in objects:
        shading = shading_for(mi, config, obj, mode)
        geometry = entry.geometry(config, obj) if entry.geometry else None
        weight = weights.get(f"object_{obj.index}")
        shape = mitsuba_mesh(mi, obj, shading.bsdf, geometry, weight)
        shading.bind(shape)
        scene[f"object_{obj.index}"] = shape
        parts.append((shape, shading))
    if hasattr(scene["integrator"], "bind"):  # the convex integrator's closed forms
        scene["integrator"].bind(parts)
    return mi.load_dict(scene, optimize=False), parts


@functools.cache
def switch_class(variant: str):
    """`ModeSwitch` for a Mitsuba variant."""
    mi = load_mitsuba(variant)

    class ModeSwitch(mi.BSDF):
        """A shape's BSDF in a job's one scene: it forwards every call to the BSDF of the
        mode being rendered (`JobScene.use`). A Python BSDF is traced into the kernel at
        each render, so switching costs nothing at run time, and the mesh, its BVH and the
        textures are built once per job instead of once per mode."""

        def __init__(self, bsdf):
            super().__init__(mi.Properties())
            self.select(bsdf)

        def select(self, bsdf) -> None:
            self.current = bsdf
            self.m_flags = bsdf.m_flags
            self.m_components = [bsdf.flags(i) for i in range(bsdf.component_count())]

        def sample(self, ctx, si, sample1, sample2, active=True):
            return self.current.sample(ctx, si, sample1, sample2, active)

        def eval(self, ctx, si, wo, active=True):
            return self.current.eval(ctx, si, wo, active)

        def pdf(self, ctx, si, wo, active=True):
            return self.current.pdf(ctx, si, wo, active)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.current.eval_pdf(ctx, si, wo, active)

        def eval_diffuse_reflectance(self, si, active=True):
            return self.current.eval_diffuse_reflectance(si, active)

        def traverse(self, callback):
            pass  # nothing differentiable is exposed

        def to_string(self):
            return f"ModeSwitch[{self.current}]"

    return ModeSwitch


class JobScene:
    """One Mitsuba scene for every mode of a job that renders the objects' own meshes: the
    meshes (with their tangent attributes), their BVH, the sensor and the emitters are
    built once; `use(mode)` gives each shape that mode's BSDF, bound once per mode.

    Objects that shade alike are one shape (`nmcompare.scene.groups`): `groups[k]` lists
    the objects of shape k, and `first_hit` maps its hits back to them.

    Measured on a 1M-triangle asset: building the mesh and its BVH took 1.8 s, which the
    per-mode scenes (`build_scene`) paid once per mode.
    """

    def __init__(self, mi, config: SceneConfig, objects: list[PreparedObject], plan=None):
        self.mi, self.config, self.objects, self.plan = mi, config, objects, plan
        self.groups = group_objects(objects)
        self.leads = [objects[int(g.members[0])] for g in self.groups]  # material and maps
        self.shadings: dict[str, list[Shading]] = {}
        first = [shading_for(mi, config, obj, "flat") for obj in self.leads]
        switch = switch_class(mi.variant())
        self.switches = [switch(shading.bsdf) for shading in first]
        sampler = plan.sampler_dict(config.scene.render.spp) if plan is not None else None
        scene = {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": plan_max_depth(config, objects)},
            "sensor": sensor_dict(mi, config, sampler),
            **emitter_dicts(config, plan.lights if plan is not None else None),
        }
        self.shapes = []
        for group, bsdf in zip(self.groups, self.switches, strict=True):
            obj = group.merged(objects)
            shape = mitsuba_mesh(mi, obj, bsdf)
            del obj  # a merged copy: Mitsuba holds the mesh now
            scene[f"object_{self.leads[len(self.shapes)].index}"] = shape
            self.shapes.append(shape)
        self.scene = mi.load_dict(scene, optimize=False)
        self.shadings["flat"] = first

    def use(self, mode: str) -> list[tuple[object, Shading]]:
        """Switch every shape to `mode`'s BSDF; its (shape, Shading) pairs, one per group.
        Not for modes with their own geometry (`Mode.changes_geometry`): `build_scene`."""
        if modes_registry.get(mode).changes_geometry:
            raise ValueError(f"mode {mode} renders its own geometry: use build_scene")
        if mode not in self.shadings:
            made = [shading_for(self.mi, self.config, obj, mode) for obj in self.leads]
            for shape, shading in zip(self.shapes, made, strict=True):
                shading.bind(shape)
            self.shadings[mode] = made
        parts = list(zip(self.shapes, self.shadings[mode], strict=True))
        for switch, (_, shading) in zip(self.switches, parts, strict=True):
            switch.select(shading.bsdf)
        return parts

    def integrator(self, mode: str):
        """The plan's integrator for `mode`, loaded and bound to its parts (`use` first)."""
        if self.plan is None:
            made = {"type": "path", "max_depth": plan_max_depth(self.config, self.objects)}
        else:
            made = self.plan.integrator_dict(self.mi, mode)
        if isinstance(made, dict):
            return self.mi.load_dict(made)
        if hasattr(made, "bind"):  # the convex integrator's closed forms
            made.bind(list(zip(self.shapes, self.shadings[mode], strict=True)))
        return made
