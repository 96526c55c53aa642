import os

# Tests are sized for 2 CPU cores; keep XLA from spawning more threads than that.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

import pytest


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    # One process runs hundreds of compilations; freeing each module's executables keeps its
    # memory flat (a long run once crashed inside XLA's CPU compiler after ~160 tests).
    yield
    import jax

    jax.clear_caches()
