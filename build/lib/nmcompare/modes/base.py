"""What a shading mode is (`Mode`) and what it gives an object (`Shading`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from nmcompare.modes.texture import texture


@dataclass
class Shading:
    """An object's BSDF in one mode and its world-space normals at a hit.

    `normal` is the normal the BSDF shades with; `mapped_normal` is the normal map's
    normal through the mode's tangent frame *before* the below-surface policy (our bend
    toward a grazing viewer, Mitsuba's flip), which is what tangent validation compares.
    """

    bsdf: object
    normal: object  # callable(si, active) -> mi.Vector3f
    mapped_normal: object = None  # same signature; None: equal to `normal`

    def __post_init__(self):
        if self.mapped_normal is None:
            self.mapped_normal = self.normal

    def bind(self, shape) -> None:
        """Give a BSDF that reads mesh attributes (the TBN shader) its mesh's buffers."""
        if hasattr(self.bsdf, "bind"):
            self.bsdf.bind(shape)


@dataclass(frozen=True)
class Mode:
    """One shading mode, as every command sees it."""

    name: str
    summary: str
    """One line: what the mode does (help texts, `nmcompare plan`)."""
    shading: Callable
    """(mi, config, obj) -> Shading, for an object that has a normal map (or for every
    object when `uses_normal_map` is False)."""
    uses_normal_map: bool
    """False: the mode ignores the map. True: without a map the mode equals `flat`, so
    `shading_for` gives `flat` and the effect plan renders it once."""
    tangent_frame: bool
    """Its mapped normal goes through a tangent frame: `validate` compares it."""
    changes_geometry: bool = False
    """It renders other geometry than the mesh (e.g. displaced relief): the effect plan
    cannot take the mesh's convexity for the rendered surface's."""
    geometry: Callable | None = None
    """(config, obj) -> the mesh rendered instead of the object's (`relief.ReliefMesh`), or
    None for the object's own; only for `changes_geometry` modes."""
    in_default: bool = True
    """Rendered when a scene file lists no `modes`. Costly modes (a relief of millions of
    triangles, say) are False: a user asks for them by name."""


def nested_bsdf(mi, obj):
    """The material under every mode: Mitsuba's `diffuse` with the object's albedo."""
    return mi.load_dict({"type": "diffuse", "reflectance": texture(mi, obj.albedo, obj.filter)})


def normal_texture(mi, obj):
    return texture(mi, obj.normal_map, obj.filter)


def perturbed_shading(mi, obj, bsdf_class) -> Shading:
    """The Shading of one of nmcompare's perturbed-normal BSDFs (`modes.perturbed`): it
    shades with its bent frame's normal and validates with the normal before the bend."""
    bsdf = bsdf_class(nested_bsdf(mi, obj), normal_texture(mi, obj))
    return Shading(
        bsdf,
        lambda si, active=True: bsdf.shading_frame(si, active).n,
        lambda si, active=True: bsdf.world_normal(si, active)[0],
    )
