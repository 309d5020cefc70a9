"""Build script for the optional C core of the frame codec; metadata lives in pyproject.toml."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "hdrive_hil.protocol._fastcodec",
            sources=["hdrive_hil/protocol/_fastcodec.c"],
            extra_compile_args=["-O2", "-std=c99"],
            optional=True,  # no compiler: fall back to the generated pure-Python codec
        )
    ]
)
