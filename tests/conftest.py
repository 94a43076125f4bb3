"""Suite-wide test settings.

Hypothesis: no per-example deadline (the machine is shared and timing is not what these tests
test), and under CI (CI=true) a derandomized run, so a red CI is reproducible from its log;
locally the search stays random and finds new cases.
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("local", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "local")
