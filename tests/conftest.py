"""Shared fixtures: fixed seeds, Mitsuba, the hypothesis profile (helpers: :mod:`tests.helpers`)."""

import numpy as np
import pytest

pytest_plugins = ["shbake.testing"]  # the image_regression fixture

from hypothesis import settings as _hyp  # noqa: E402

# Property-based tests: a fixed seed (derandomize), no example database (a clean clone and a
# developer's machine run the same examples), no per-example deadline (Mitsuba's first JIT).
_hyp.register_profile("shbake", derandomize=True, database=None, deadline=None,
                      print_blob=True)
_hyp.load_profile("shbake")

@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def mi():
    from shbake.backend import mitsuba

    return mitsuba()
