"""Suite-wide test settings and hooks.

Hypothesis profiles: ``ci`` (chosen when the environment has ``CI`` set, as `.ci/run` does) is
derandomized, so a landing never depends on which random examples a run happened to draw: the same
commit draws the same examples every time.  ``dev`` (the default elsewhere) draws fresh examples
each run, which is how new counter-examples get found; a failure it finds is printed with the
example and stored in the local ``.hypothesis`` database, so it can be made a regression case.
Select one explicitly with ``HYPOTHESIS_PROFILE=ci|dev``.
"""
from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

from support.firmware import require_firmware

# No deadline and no too-slow health check in either profile: both are wall-clock thresholds, and this
# kind of host drifts 3x in speed, so they would fail at random rather than find a bug.
_NO_CLOCK = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
settings.register_profile("ci", derandomize=True, database=None, print_blob=True, **_NO_CLOCK)
settings.register_profile("dev", print_blob=True, **_NO_CLOCK)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI") else "dev"))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked ``firmware`` need the AVR build: built once here, or all skipped from this one
    place with one reason (a single line in the ``-ra`` summary)."""
    if item.get_closest_marker("firmware") is not None:
        require_firmware()
