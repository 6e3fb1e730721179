"""nmcompare: what tangent space does to normal mapping, path traced and checked.

Importing the package does not import Mitsuba or Dr.Jit: `nmcompare.backend` does that,
after `nmcompare.llvm` has found a libLLVM that Dr.Jit's LLVM backend can use.
"""

__version__ = "0.1.0"
