"""Build the optional CPU pair kernel (jaxdem/_kernels/pair_forces.cc) against jaxlib's XLA FFI headers.

Everything else is in pyproject.toml. If the compiler or the headers are missing the build goes
on without the kernel and jaxdem runs its pure-JAX path (`jaxdem.pair_kernel.available()`).
"""

import importlib.util
import os

from setuptools import Extension, setup


def _ffi_include() -> list[str]:
    spec = importlib.util.find_spec("jaxlib")
    if spec is None or not spec.submodule_search_locations:
        return []
    inc = os.path.join(list(spec.submodule_search_locations)[0], "include")
    return [inc] if os.path.exists(os.path.join(inc, "xla", "ffi", "api", "ffi.h")) else []


include = _ffi_include()
ext = [Extension("jaxdem._pair_forces", ["jaxdem/_kernels/pair_forces.cc"], include_dirs=include, language="c++",
                 extra_compile_args=["-std=c++17", "-O3", "-fno-math-errno", "-fno-trapping-math"],
                 extra_link_args=["-pthread"], optional=True)] if include else []
setup(ext_modules=ext)
