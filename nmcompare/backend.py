"""The single place that imports Mitsuba and picks its variant.

Every other module gets Mitsuba through `load_mitsuba()`, so a missing GPU or LLVM is one
clear sentence instead of an abort. `import nmcompare` has already pointed
DRJIT_LIBLLVM_PATH at a usable libLLVM (`llvm.prepare`); here drjit is imported, and then
asked which LLVM its backend really runs, before any kernel is compiled: drjit or mitsuba
may have been imported before nmcompare, with the system's LLVM 15.
"""

from __future__ import annotations

import functools
import sys

from .errors import UserError
from .llvm import check_drjit_backend, ensure_libllvm

DEFAULT_VARIANT = "llvm_ad_rgb"
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")


@functools.cache
def _import_mitsuba():
    if "drjit" not in sys.modules:
        ensure_libllvm()  # the clear error where no usable libLLVM exists
    import drjit  # noqa: F401  (imported for its side effect of loading libLLVM)
    import mitsuba

    return mitsuba


def load_mitsuba(variant: str = DEFAULT_VARIANT):
    """Import mitsuba with `variant` active and return the module."""
    if variant not in SUPPORTED_VARIANTS:
        raise UserError(
            f"Variant '{variant}' is not supported; use one of {', '.join(SUPPORTED_VARIANTS)}."
        )
    mi = _import_mitsuba()
    if variant.startswith("llvm"):
        _check_llvm_backend()
    if mi.variant() != variant:
        if variant not in mi.variants():
            raise UserError(f"This Mitsuba build has no '{variant}' variant.")
        if variant.startswith("cuda"):
            import drjit as dr

            if not dr.has_backend(dr.JitBackend.CUDA):
                raise UserError(
                    f"Variant '{variant}' needs an NVIDIA GPU with a CUDA driver and none was "
                    "found; use render.variant: llvm_ad_rgb."
                )
        try:
            mi.set_variant(variant)
        except (ImportError, RuntimeError) as err:
            raise UserError(f"Mitsuba variant '{variant}' cannot start here: {err}") from None
    return mi


@functools.cache
def _check_llvm_backend() -> None:
    check_drjit_backend()  # raises where the backend is off or would abort; cached once it passes
