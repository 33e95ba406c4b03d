"""Shared pytest configuration: Hypothesis profiles for the property-based tests.

Select a profile with the environment variable ``HYPOTHESIS_PROFILE`` (default ``"ci"``):

``ci``
    The default suite.  ``CI_EXAMPLES`` examples per property (``CI_EXAMPLES_SLOW`` for the
    properties that run a full estimation per example), derandomised so that a CI run is
    reproducible, no example database written to the checkout, no deadline (the 2-core
    machine is shared and timings are noisy).
``long``
    Occasional deep runs: ``LONG_EXAMPLES`` examples per property, random seeds, the example
    database kept under ``.hypothesis/`` so that failures replay.  Run as::

        HYPOTHESIS_PROFILE=long .venv/bin/pytest tests/test_properties*.py tests/test_degenerate*.py

``dev``
    A quick smoke profile (10 examples) while editing.

A property that runs a solver per example scales its own example count from the profile's
``max_examples`` with :func:`examples` so that the ratio between cheap and expensive properties
stays the same in every profile.

The compiled kernels (``ds2f_opt/_jit.py``): the suite sets ``DS2F_OPT_BACKGROUND_COMPILE=0``
unless it is set already, so that on a cold cache (a clean clone in CI) the test process and
the processes it starts compile their kernels themselves, as before the background
compilation: every test runs the compiled kernels, and no test starts a background process
except the tests of that mechanism (``tests/test_kernels.py``), which control it.
``DS2F_OPT_BACKGROUND_COMPILE=1 pytest ...`` runs the suite as a user's process would.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

from ds2f_opt._jit import BACKGROUND_COMPILE_ENV

os.environ.setdefault(BACKGROUND_COMPILE_ENV, "0")

#: Examples per cheap property (geometry, couples, validation) in the CI profile.
CI_EXAMPLES = 60
#: Examples per property that runs one or more full estimations per example, in the CI profile.
CI_EXAMPLES_SLOW = 20
#: Examples per cheap property in the long profile (expensive ones get a quarter).
LONG_EXAMPLES = 1000

_COMMON = {
    "deadline": None,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large],
    "print_blob": True,
}

settings.register_profile(
    "ci", max_examples=CI_EXAMPLES, derandomize=True, database=None, **_COMMON
)
settings.register_profile("long", max_examples=LONG_EXAMPLES, **_COMMON)
settings.register_profile("dev", max_examples=10, derandomize=True, database=None, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def examples(fraction: float = CI_EXAMPLES_SLOW / CI_EXAMPLES) -> int:
    """Examples for an expensive property: ``fraction`` of the active profile's count (>= 5)."""
    return max(5, round(settings.default.max_examples * fraction))
