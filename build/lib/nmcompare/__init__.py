"""nmcompare: what tangent space does to normal mapping, path traced and checked.

    import nmcompare as nm

    config = nm.load_scene("cube")               # a YAML scene, a mesh file or a packaged scene
    objects = nm.prepare(config)                 # meshes, tangents and texels (numpy)
    result = nm.render(config, ["mitsuba", "tbn"], spp=16, objects=objects)
    nm.write_outputs(result, "out")              # out/cube.exr and out/cube.png
    report = nm.validate(config, objects)        # per-pixel angles against the raster

Importing the package imports neither Mitsuba nor Dr.Jit (each name below is loaded when
first used), but it points DRJIT_LIBLLVM_PATH at a libLLVM that Dr.Jit's LLVM backend can
use: drjit picks its libLLVM the moment it is imported, so `import nmcompare` before drjit
or mitsuba.
"""

from __future__ import annotations

from importlib import import_module

from nmcompare.core import llvm as _llvm

__version__ = "0.1.0"

_API = {
    "load_scene": ("nmcompare.assets.asset", "load_scene"),
    "prepare": ("nmcompare.scene.prepare", "prepare_objects"),
    "render": ("nmcompare.rendering.renderer", "render"),
    "write_outputs": ("nmcompare.present.render_files", "write_outputs"),
    "validate": ("nmcompare.checks.validate", "validate"),
    "validate_asset": ("nmcompare.assets.asset", "validate_asset"),
    "validate_library": ("nmcompare.assets.library", "validate_library"),
    "bench": ("nmcompare.checks.bench", "bench"),
    "stress": ("nmcompare.checks.stress", "stress"),
    "furnace": ("nmcompare.checks.furnace", "furnace"),
    "modes": ("nmcompare.modes", None),
    "Mode": ("nmcompare.modes.base", "Mode"),
    "UserError": ("nmcompare.core.errors", "UserError"),
}
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    """The API's names, each imported on first use (PEP 562)."""
    try:
        module, attribute = _API[name]
    except KeyError:
        raise AttributeError(f"module 'nmcompare' has no attribute {name!r}") from None
    value = import_module(module)
    value = value if attribute is None else getattr(value, attribute)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


_llvm.prepare()
