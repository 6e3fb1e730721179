"""nmcompare: what tangent space does to normal mapping, path traced and checked.

Importing the package does not import Mitsuba or Dr.Jit (`nmcompare.backend` does that), but
it does point DRJIT_LIBLLVM_PATH at a libLLVM that Dr.Jit's LLVM backend can use: drjit
picks its libLLVM the moment it is imported, so `import nmcompare` before drjit or mitsuba.
"""

from . import llvm as _llvm

__version__ = "0.1.0"

_llvm.prepare()
