"""Shared hypothesis settings.

``HYPOTHESIS_PROFILE=thorough python -m pytest tests`` runs the property tests with many more
examples; the ``default`` profile keeps the whole suite quick. Compiled kernels make the first
call slow, so no per-example deadline is set.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

_COMMON = dict(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.register_profile("default", max_examples=100, **_COMMON)
settings.register_profile("thorough", max_examples=1000, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
