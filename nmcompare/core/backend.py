"""The single place that imports Mitsuba and picks its variant.

Every other module gets Mitsuba through `load_mitsuba()`, so a missing GPU or LLVM is one
clear sentence instead of an abort. `import nmcompare` has already pointed
DRJIT_LIBLLVM_PATH at a usable libLLVM (`llvm.prepare`); here drjit is imported, and then
asked which LLVM its backend really runs, before any kernel is compiled: drjit or mitsuba
may have been imported before nmcompare, with the system's LLVM 15.
"""

from __future__ import annotations

import functools
import os
import sys

from nmcompare.core.errors import UserError
from nmcompare.core.llvm import check_drjit_backend, ensure_libllvm
from nmcompare.core.signals import deferred_signals

DEFAULT_VARIANT = "llvm_ad_rgb"
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
THREADS_ENV = "NMCOMPARE_DRJIT_THREADS"
"""Dr.Jit's thread count, when set: `nmcompare.assets.library` gives each of N parallel workers
its share of the cores (Dr.Jit has no environment variable of its own for it)."""


@functools.cache
def import_mitsuba():
    """The mitsuba module, imported once, no variant chosen (for readers such as 16-bit PNG
    that need only its Bitmap). Signals are held back meanwhile: one raised inside Dr.Jit's
    extension initialisation left `drjit` half-imported (a NameError, found by the fuzzer:
    SIGHUP 124 ms into a render reading a 16-bit PNG)."""
    with deferred_signals():
        if "drjit" not in sys.modules:
            ensure_libllvm()  # the clear error where no usable libLLVM exists
        import drjit  # (imported first for its side effect of loading libLLVM)
        import mitsuba

        if os.environ.get(THREADS_ENV, "").isdigit() and int(os.environ[THREADS_ENV]) > 0:
            drjit.set_thread_count(int(os.environ[THREADS_ENV]))

    return mitsuba


def load_mitsuba(variant: str = DEFAULT_VARIANT):
    """Import mitsuba with `variant` active and return the module. Signals are held back
    meanwhile: one raised inside the extension's initialisation would come out as an
    ImportError, which reads as "cannot start here"."""
    with deferred_signals():
        return _load(variant)


def _load(variant: str):
    if variant not in SUPPORTED_VARIANTS:
        raise UserError(
            f"Variant '{variant}' is not supported; use one of {', '.join(SUPPORTED_VARIANTS)}."
        )
    mi = import_mitsuba()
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
