"""Suite-wide test settings.

Hypothesis profiles: ``ci`` (chosen when the environment has ``CI`` set, as `.ci/run` does) is
derandomized, so a landing never depends on which random examples a run happened to draw: the same
commit draws the same examples every time.  ``dev`` (the default elsewhere) draws fresh examples
each run, which is how new counter-examples get found; a failure it finds is printed with the
example and stored in the local ``.hypothesis`` database, so it can be made a regression case.
Select one explicitly with ``HYPOTHESIS_PROFILE=ci|dev``.
"""
from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

# No deadline and no too-slow health check in either profile: both are wall-clock thresholds, and this
# kind of host drifts 3x in speed, so they would fail at random rather than find a bug.
_NO_CLOCK = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
settings.register_profile("ci", derandomize=True, database=None, print_blob=True, **_NO_CLOCK)
settings.register_profile("dev", print_blob=True, **_NO_CLOCK)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI") else "dev"))
