"""Builds the C core, tracer._core. The kernels are compiled twice, once per precision:
tr_float.c and tr_double.c each include the same kernel sources with another `real` type."""
from glob import glob

from setuptools import Extension, setup

core = Extension(
    "tracer._core",
    sources=["tracer/csrc/binding.c", "tracer/csrc/tr_float.c", "tracer/csrc/tr_double.c",
             "tracer/csrc/tr_threads.c", "tracer/csrc/tr_params.c", "tracer/csrc/tr_isa.c"],
    include_dirs=["tracer/csrc", "tracer/include"],
    depends=sorted(glob("tracer/csrc/*.h") + glob("tracer/include/tracer/*.h") + glob("tracer/csrc/*.c") + glob("tracer/csrc/*.inc")),
    extra_compile_args=["-std=c11", "-O3", "-fno-math-errno", "-ffp-contract=off",
                        "-Wall", "-Wextra", "-Werror=unused-const-variable", "-Wno-unused-parameter", "-Wno-missing-field-initializers", "-Wno-psabi"],
    extra_link_args=["-lpthread", "-lm"],
)
setup(ext_modules=[core])
