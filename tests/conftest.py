"""Shared test settings.

Under CI (the CI environment variable is set, as `.ci/run` has it) hypothesis runs derandomised, so a
landing never depends on a random draw; locally it keeps exploring new examples on every run.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
