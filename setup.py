"""The optional compiled kernels (docs/kernels.md): rlc_cli/uncertainty/_kernels_c.pyx, built by `pip install` (and so
by `make install`) where Cython and a C compiler are. Everything else is in pyproject.toml. The extension is
optional: without a compiler (or if its build fails) the install goes on without it and the package runs the numpy
reference, with a one-line notice when a kernel is first needed (rlc_cli/uncertainty/_kernels.py)."""
import sys

from setuptools import setup
from setuptools.command.build_ext import build_ext


class OptionalBuildExt(build_ext):
    """build_ext whose failure is a notice, not an error (the numpy reference is the fallback)."""

    def run(self):
        try:
            super().run()
        except Exception as e:  # noqa: BLE001 - no compiler, no headers: the install goes on without the kernels
            self._notice(e)

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as e:  # noqa: BLE001
            self._notice(e)

    @staticmethod
    def _notice(e):
        print(f"rlc: the compiled kernels were not built ({type(e).__name__}: {e}); the numpy reference will be used",
              file=sys.stderr)


def extensions():
    try:
        from Cython.Build import cythonize
    except ImportError as e:
        OptionalBuildExt._notice(e)
        return []
    from setuptools import Extension
    exts = [Extension("rlc_cli.uncertainty._kernels_c", ["rlc_cli/uncertainty/_kernels_c.pyx"], optional=True),
            Extension("rlc_cli.core._condensed_c", ["rlc_cli/core/_condensed_c.pyx"], optional=True)]
    try:
        return cythonize(exts, build_dir="build/cython", language_level=3, quiet=True)
    except Exception as e:  # noqa: BLE001
        OptionalBuildExt._notice(e)
        return []


setup(ext_modules=extensions(), cmdclass={"build_ext": OptionalBuildExt})
