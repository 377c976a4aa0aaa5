"""The crowd tables' intervals against scipy and a limit, and the rows on hand-built results."""

from __future__ import annotations

import math

import pytest
from scipy.stats import binomtest

from experiments.crowd_tables import crowd_rows, markdown, newcombe, wilson


@pytest.mark.parametrize("k, n", [(0, 10), (3, 68), (17, 200), (50, 50), (81, 263)])
def test_wilson_is_scipys(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-9)


def test_newcombe_is_symmetric_and_tends_to_wilson_when_one_rate_is_known():
    d, lo, hi = newcombe(5, 100, 5, 100)
    assert d == 0.0 and lo == pytest.approx(-hi)
    low, high = wilson(5, 100)
    d, lo, hi = newcombe(5, 100, 10**8, 10**9)  # p2 = 0.1, known to 1e-5
    assert d == pytest.approx(-0.05) and lo == pytest.approx(low - 0.1, abs=1e-4)
    assert hi == pytest.approx(high - 0.1, abs=1e-4)


def _row(agent, contact, reached=True):
    return {"agent": agent, "reached": reached, "collision_human": contact, "contact_robot_caused": False,
            "min_distance_truth": math.inf if not contact else -0.01, "violation_steps_truth": 2,
            "intimate_share": 0.1, "personal_share": 0.2, "path_irregularity": 1.0, "jerk": 3.0}


def test_rows_pool_the_groups():
    groups = {"a": [_row("ours", False), _row("ours", True)], "b": [_row("ours", False, reached=False)]}
    rows = crowd_rows(groups, pool=True)
    assert [(r["group"], r["episodes"], r["human_contacts"]) for r in rows] == [("a", 2, 1), ("b", 1, 0),
                                                                                ("all", 3, 1)]
    assert rows[1]["min_distance_truth"] is None and rows[2]["success"] == pytest.approx(2 / 3)
    assert markdown(rows).count("\n") == 4
