"""Textures of raw texels for the modes' BSDFs: one Mitsuba texture per texel array while a
scene holds it, looked up under the hit mask (`HitMaskedTexture`)."""

from __future__ import annotations

import functools
import weakref
from types import SimpleNamespace

import numpy as np

from nmcompare.core.backend import load_mitsuba

_TEXTURES = weakref.WeakValueDictionary()
"""(variant, id(texels), filter) -> bitmap texture, while a scene holds it: the objects of
a mesh file's parts that share one image (`scene.prepare.SharedInputs`) share one texture."""


def rgb_dict(value) -> dict:
    """A Mitsuba `rgb` spectrum of a colour."""
    return {"type": "rgb", "value": [float(c) for c in value]}


def texture_dict(mi, texels: np.ndarray, filter_type: str) -> dict:
    """Raw float texels as a Mitsuba texture (1x1 becomes a constant)."""
    if texels.shape[:2] == (1, 1):
        return rgb_dict(texels[0, 0])
    return {
        "type": "bitmap",
        "data": mi.TensorXf(np.ascontiguousarray(texels, dtype=np.float32)),
        "raw": True,
        "filter_type": filter_type,
        "wrap_mode": "repeat",
    }


def texture(mi, texels, filter_type):
    """A texture of raw texels; a bitmap looks up under the hit mask
    (`HitMaskedTexture`: one lookup serves all BSDF calls at a point)."""
    if texels.shape[:2] == (1, 1):  # a constant: nothing worth sharing
        return mi.load_dict(texture_dict(mi, texels, filter_type))
    key = (mi.variant(), id(texels), filter_type)
    made = _TEXTURES.get(key)
    if made is not None:
        return made
    loaded = mi.load_dict(texture_dict(mi, texels, filter_type))
    made = classes(mi.variant()).HitMaskedTexture(loaded, texels, filter_type)
    try:  # an id is reused once its array is freed: forget it then
        weakref.finalize(texels, _TEXTURES.pop, key, None)
    except TypeError:  # not weak-referenceable: not shared
        return made
    _TEXTURES[key] = made
    return made


@functools.cache
def classes(variant: str) -> SimpleNamespace:
    """`HitMaskedTexture` and `packed_texels` for a Mitsuba variant."""
    mi = load_mitsuba(variant)
    import drjit as dr  # deferred: Dr.Jit loads with Mitsuba's variant

    class Packed:
        """Holds one packed texel array; textures keep it alive, the cache only weakly."""

        __slots__ = ("__weakref__", "array")

        def __init__(self, array):
            self.array = array

    packed_cache = weakref.WeakValueDictionary()  # id(texels) -> Packed

    def packed_texels(texels) -> Packed:
        """`texels` padded to 4 floats per texel as a Dr.Jit array, shared by the textures
        of one texels array (a model's albedo and normal map serve the `flat` scene and
        every mode's BSDFs): one 256 MB copy of a 4k map per texture held five at once
        (validate of benchmarks/bench_assets.py: peak RSS 3.46 GiB; shared: 2.66 GiB).
        Dropped when the last texture or the texels array goes; the texels must not be
        changed in place after a texture is made of them."""
        key = id(texels)
        held = packed_cache.get(key)
        if held is not None:
            return held
        h, w = texels.shape[:2]
        packed = np.zeros((h, w, 4), np.float32)
        packed[..., :3] = texels[..., :3]
        held = Packed(mi.Float(packed.ravel()))
        del packed
        try:  # an id is reused only after its array is freed: forget it then
            weakref.finalize(texels, packed_cache.pop, key, None)
        except TypeError:  # not weak-referenceable: not shared
            return held
        packed_cache[key] = held
        return held

    packed_texels.cache = packed_cache  # for the tests

    class HitMaskedTexture(mi.Texture):
        """A bitmap texture that looks up under the hit mask (`si.is_valid()`), whatever
        mask the caller passes, with its resolution as a literal.

        A BSDF masks its texture lookup by its own direction test (Mitsuba's `diffuse`
        by `cos_theta_o > 0`), so the lookups of several BSDF calls at one surface point
        are gathers under different masks, which Dr.Jit's value numbering cannot merge.
        Under one mask they are identical and the kernel does them once. The values on
        the lanes the caller masked off are discarded by the caller, as before.

        The lookup is Dr.Jit's `Texture` arithmetic (repeat wrap; bilinear at
        uv * res - 0.5, or nearest) on texels padded to 4 floats (one packet gather
        per corner), done here rather than by the inner `bitmap` (kept for `mean`,
        `max`, `resolution` and as the reference of the tests, within 2e-7): Mitsuba
        keeps the resolution in opaque variables, so two textures of one size (albedo
        and normal map) compute their texel indices twice and the wrap divides at run
        time; as literals the index work of both is one copy. Measured in
        benchmarks/bench_plan.py (--profile).
        """

        def __init__(self, inner, texels=None, filter_type="bilinear"):
            super().__init__(mi.Properties())
            self.inner = inner
            self.packed = None
            if texels is not None:
                self.held = packed_texels(texels)  # keeps the shared array alive
                self.packed = self.held.array
                self.shape, self.nearest = texels.shape[:2], filter_type == "nearest"

        def _lookup(self, si):
            active = si.is_valid()
            if self.packed is None:
                return self.inner.eval(si, active)
            h, w = self.shape

            def index(pos, n):  # repeat wrap of an integer texel coordinate
                i = mi.Int32(dr.clip(pos, -(2.0**30), 2.0**30))
                if n & (n - 1) == 0:  # two's complement: i & (n - 1) is in [0, n) already
                    return i & (n - 1)
                i = i % n
                return dr.clip(dr.select(i < 0, i + n, i), 0, n - 1)

            def texel(x, y):
                v = dr.gather(mi.Vector4f, self.packed, mi.UInt32(y * w + x), active)
                return mi.Color3f(v.x, v.y, v.z)

            u, v = si.uv.x, si.uv.y
            if self.nearest:
                return texel(index(dr.floor(u * w), w), index(dr.floor(v * h), h))
            px, py = dr.fma(u, w, -0.5), dr.fma(v, h, -0.5)
            fx, fy = dr.floor(px), dr.floor(py)
            tx, ty = px - fx, py - fy
            x0, x1 = index(fx, w), index(fx + 1.0, w)
            y0, y1 = index(fy, h), index(fy + 1.0, h)
            top = dr.lerp(texel(x0, y0), texel(x1, y0), tx)
            return dr.lerp(top, dr.lerp(texel(x0, y1), texel(x1, y1), tx), ty)

        def eval(self, si, active=True):
            return self._lookup(si)

        def eval_1(self, si, active=True):
            return self.inner.eval_1(si, si.is_valid())

        def eval_3(self, si, active=True):
            return mi.Vector3f(self._lookup(si))

        def mean(self):
            return self.inner.mean()

        def max(self):
            return self.inner.max()

        def is_spatially_varying(self):
            return self.inner.is_spatially_varying()

        def resolution(self):
            return self.inner.resolution()

        def traverse(self, callback):
            pass  # nothing differentiable is exposed

        def to_string(self):
            return f"HitMaskedTexture[{self.inner}]"

    return SimpleNamespace(HitMaskedTexture=HitMaskedTexture, packed_texels=packed_texels)
