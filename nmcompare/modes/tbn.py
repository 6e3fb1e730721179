"""`tbn`: nmcompare's TBN shader, per-vertex tangents with handedness, B = w * cross(N, T)."""

from __future__ import annotations

from .base import Mode, Shading, perturbed_shading


def shading(mi, config, obj) -> Shading:
    return perturbed_shading(mi, obj, "TangentSpaceBSDF")


MODE = Mode(
    name="tbn",
    summary="nmcompare's TBN shader: per-vertex tangents and handedness, B = w * cross(N, T)",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=True,
)
