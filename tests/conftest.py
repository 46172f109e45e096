"""Shared test settings and fixtures.

Hypothesis runs derandomised by default (CI and the README's test command alike), so a run
never depends on a random draw: the Quick start must pass in any fresh clone. Set
UVS_HYPOTHESIS_EXPLORE=1 to draw new examples on every run, which is how a developer hunts for
the cases the fixed draw misses (a fixed draw missed one in test_depth.py).
"""

import os

import pytest
from hypothesis import settings

settings.register_profile("fixed", derandomize=True, print_blob=True)
settings.register_profile("explore", print_blob=True)
settings.load_profile("explore" if os.environ.get("UVS_HYPOTHESIS_EXPLORE") else "fixed")


@pytest.fixture(scope="session")
def short_logs(tmp_path_factory):
    """``short_logs(fmt="mcap", frames=SHORT_FRAMES)``: the path of a short copy of the approach
    fixture (uvs_testing.short_log), made once per test process and shared by every test that
    reads it."""
    from uvs_testing import SHORT_FRAMES, short_log

    directory = tmp_path_factory.mktemp("short_logs")
    return lambda fmt="mcap", frames=SHORT_FRAMES: short_log(directory, fmt, frames)
