"""Shared test helpers."""

import os
import tempfile

import numpy as np
import pytest


@pytest.fixture
def rng():
    """A seeded generator: random tests are repeatable."""
    return np.random.default_rng(20081)


@pytest.fixture(scope="session", autouse=True)
def _writable_compile_cache(tmp_path_factory):
    """The compiled-derivative tests need a writable cache for the C libraries; where the
    user's is not writable (a read-only home on a CI runner), the session uses a temporary one
    instead of falling back to the virtual machine."""
    from armocp.export import cache_dir

    try:
        cache_dir().mkdir(parents=True, exist_ok=True)
        tempfile.NamedTemporaryFile(dir=cache_dir()).close()
    except OSError:
        os.environ["ARMOCP_CACHE"] = str(tmp_path_factory.mktemp("armocp-cache"))


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: runs an optimisation or a C compiler (tens of seconds); "
                                       "deselect with -m 'not slow'")
    config.addinivalue_line("markers", "heavy: takes minutes (a large compilation); left out of the default run "
                                       "to keep it short, run with -m heavy")


@pytest.fixture(scope="session")
def bridge():
    """The native bridge for the tests that compare it with the shipped Functions or use it
    for a custom model: ``$ARMOCP_BRIDGE``, the cached build, or built now (once per machine,
    the same on-demand path a user's first custom model takes).  Skipped only when none is
    cached and there is no C++ compiler."""
    from armocp import _native, native_build
    from armocp.errors import BuildError

    if not os.environ.get("ARMOCP_BRIDGE") and native_build.cached_bridge() is None:
        try:
            native_build.find_compiler()
        except BuildError as exc:
            pytest.skip(f"the native bridge is not built and cannot be: {exc}")
    return _native.library_path("the bridge tests")
