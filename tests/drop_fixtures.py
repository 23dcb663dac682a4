"""Fixtures shared by the drop tests (import them into a test module to use them)."""
from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def plan_cache(tmp_path_factory) -> Path:
    """One plan cache for every drop test file of this run: under xdist every worker has its
    own basetemp, but they share the run's root, so each scenario's plan is solved once.
    The cache key includes the planner's code (host_tools.plan_cache.plan_key)."""
    root = tmp_path_factory.getbasetemp()
    root = root.parent if root.name.startswith("popen-gw") else root
    path = root / "tailright-plan-cache"
    path.mkdir(exist_ok=True)
    return path
