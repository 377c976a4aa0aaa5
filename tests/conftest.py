"""Shared fixtures: every test runs headless (PyBullet DIRECT)."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

# CI (CI=true) runs the property tests on a fixed seed, so a submission is judged on the same examples every
# run (Hypothesis' own advice for CI); a developer's runs keep exploring new ones.
if os.environ.get("CI"):
    from hypothesis import settings

    settings.register_profile("ci", derandomize=True, database=None)
    settings.load_profile("ci")
