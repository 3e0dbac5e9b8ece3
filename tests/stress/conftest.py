"""Shared fixtures of the stress suite: the measured margins, collected for docs/stress.md.

Each test records the figures docs/stress.md tabulates (largest overlap against its bound,
temperature excursions, ledger residuals, sweeps, non-converged steps) with
``margins(name, **figures)``. With ``STRESS_MARGINS=path`` in the environment the session
writes them there as JSON (one object per test); otherwise they are only kept in memory.
"""

from __future__ import annotations

import json
import os

import pytest

_MARGINS: dict[str, dict] = {}


@pytest.fixture
def margins(request):
    """``margins(**figures)`` records the figures of the calling test (numbers or strings)."""

    def record(**figures) -> None:
        clean = {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
                 for k, v in figures.items()}  # fmt: skip
        _MARGINS.setdefault(request.node.nodeid.split("::", 1)[-1], {}).update(clean)

    return record


def pytest_sessionfinish(session, exitstatus) -> None:
    path = os.environ.get("STRESS_MARGINS")
    if path and _MARGINS:
        with open(path, "w", encoding="utf-8") as file:
            json.dump(_MARGINS, file, indent=1, sort_keys=True, default=str)
