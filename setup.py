"""The one part of nmcompare that setuptools compiles: its tangent kernels
(nmcompare/core/_tangent_kernels.c, see nmcompare/core/tangents.py). Plain C against Python's
headers and the buffer protocol; no fused multiply-add, so that they round as the numpy
reference does. Optional: without a C compiler the install still succeeds and tangents fall
back to numpy with a warning. Everything else is in pyproject.toml."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "nmcompare.core._tangent_kernels",
            ["nmcompare/core/_tangent_kernels.c"],
            extra_compile_args=["-ffp-contract=off"],
            optional=True,
        )
    ]
)
