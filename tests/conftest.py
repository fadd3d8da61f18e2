import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "default", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "ci",
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
# CI (CI=true) replays the same derandomized examples on every run, so a landing never hangs on
# a lucky draw; local runs keep exploring new examples. HYPOTHESIS_PROFILE overrides both.
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "default")
)


@pytest.fixture(autouse=True)
def _strict_floats():
    # a NaN, overflow or 0/0 anywhere in the numerics is a bug; underflow is not
    old = np.seterr(all="raise", under="ignore")
    yield
    np.seterr(**old)


@pytest.fixture(scope="session", params=["numpy", "numba"])
def backend(request):
    """Each engine backend in turn: a property of the engine must hold on both."""
    return request.param


@pytest.fixture
def rng():
    return np.random.default_rng(20170531)


def pytest_collection_modifyitems(config, items):
    # The tests marked slow run first. xdist hands out the first quarter of the suite one
    # test at a time to each worker in turn, so the long tests are shared between the
    # workers and none of them starts near the end, when the other worker would sit idle
    # waiting for it. The sort is stable: every worker collects the same order, and the
    # rest of the suite keeps its file order (module fixtures stay shared).
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
