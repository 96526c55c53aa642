import os

# Tests are sized for 2 CPU cores; keep XLA from spawning more threads than that.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

import pytest


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    # One process runs hundreds of compilations; freeing each module's executables keeps its
    # memory flat (a long run once crashed inside XLA's CPU compiler after ~160 tests).
    # A module that switches JAX to 64-bit globally (jaxdem.enable_float64, the CLI's float64
    # runs) must not leave the later modules in it: they would run in a mode a user's 32-bit
    # session never sees (it showed as int64 -> int32 scatter FutureWarnings in test_drop).
    import jax

    x64 = bool(jax.config.jax_enable_x64)
    yield
    jax.config.update("jax_enable_x64", x64)
    jax.clear_caches()


@pytest.fixture(autouse=True, scope="session")
def _private_preparation_cache(tmp_path_factory):
    # Prepared specimens (drop plugs, SHPB specimens) are cached on disk; the tests must neither
    # read a user's cache nor leave files in it. Subprocesses and notebook kernels inherit this.
    old = os.environ.get("JAXDEM_CACHE")
    os.environ["JAXDEM_CACHE"] = str(tmp_path_factory.mktemp("jaxdem-cache"))
    yield
    if old is None:
        os.environ.pop("JAXDEM_CACHE", None)
    else:
        os.environ["JAXDEM_CACHE"] = old
