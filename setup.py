"""Build script for the optional C cores (codec, fixed-step plant, the observer strategy's
cycle); metadata in pyproject.toml.

All extensions are optional: without a compiler the install still succeeds and the pure-Python
code is used (the generated codec, the generated ``_equations.py``, ``FixedStepPlant``'s
Python step and ``ObserverStrategy``'s Python update).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "hdrive_hil.protocol._fastcodec",
            sources=["hdrive_hil/protocol/_fastcodec.c"],
            extra_compile_args=["-O2", "-std=c99"],
            optional=True,  # no compiler: fall back to the generated pure-Python codec
        ),
        Extension(
            "hdrive_hil.model._fastplant",
            sources=["hdrive_hil/model/_fastplant.c"],
            depends=["hdrive_hil/model/_equations.h"],
            # the C plant rounds as the Python one does: no fused multiply-add, no fast-math,
            # and pow(v, 2) stays a libm call (CPython's v**2 is one; GCC would make it v*v)
            extra_compile_args=[
                "-O2",
                "-std=c99",
                "-ffp-contract=off",
                "-fno-fast-math",
                "-fno-builtin-pow",
            ],
            optional=True,  # no compiler: FixedStepPlant steps in Python (_equations.py)
        ),
        Extension(
            "hdrive_hil.control._fastcycle",
            sources=["hdrive_hil/control/_fastcycle.c"],
            # rounds as the Python strategy does: no fused multiply-add, no fast-math
            extra_compile_args=["-O2", "-std=c99", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,  # no compiler: ObserverStrategy.update runs in Python
        ),
    ]
)
