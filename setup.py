"""The compiled kernels of the bake, built at install (``pip install -e .`` builds them in place).

Everything else about the distribution is in pyproject.toml. The kernels must give the numpy paths'
results to the bit (tests/test_rays.py, test_shading_kernel.py, test_raster_kernel.py,
test_padding.py), so the C is compiled as IEEE arithmetic in the order written: no fast-math, and
no ``a * b + c`` contracted into a fused multiply-add (GCC contracts by default wherever the target
has FMA: aarch64, or x86-64 with ``-march`` flags; clang within expressions). ``-fno-math-errno``
changes no result (``sqrt`` of a negative is NaN either way): it drops the libm call that sets
``errno`` after every square root's check. Where the extensions are not built, the bake takes the
numpy / ctypes / SciPy paths, with the same results.
"""

from Cython.Build import cythonize
from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

IEEE_FLAGS = {
    "unix": ["-O3", "-fno-fast-math", "-ffp-contract=off", "-fno-math-errno"],
    "msvc": ["/O2", "/fp:precise"],  # precise: no contraction (Visual Studio 2022 and later)
}


class IEEEBuildExt(build_ext):
    """``build_ext`` with the compiler's flags for exact IEEE arithmetic (:data:`IEEE_FLAGS`)."""

    def build_extensions(self):
        flags = IEEE_FLAGS.get(self.compiler.compiler_type, IEEE_FLAGS["unix"])
        for ext in self.extensions:
            ext.extra_compile_args = list(flags) + list(ext.extra_compile_args or [])
        super().build_extensions()


KERNELS = [
    Extension("pipeline.asset._kernels", ["pipeline/asset/_kernels.pyx"]),
    Extension("pipeline.bake._kernels", ["pipeline/bake/_kernels.pyx"]),
    Extension("pipeline.geometry._kernels", ["pipeline/geometry/_kernels.pyx"]),
    Extension("pipeline.geometry._cone", ["pipeline/geometry/_cone.pyx"], depends=["pipeline/geometry/_cone_simd.h"]),
]

setup(ext_modules=cythonize(KERNELS, language_level=3), cmdclass={"build_ext": IEEEBuildExt})
