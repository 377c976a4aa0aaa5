"""experiments/pooled_table.py: the per-agent tables of docs/rl.md, on hand-made rows."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "pooled_table", Path(__file__).resolve().parents[2] / "experiments" / "pooled_table.py")
pooled_table = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(pooled_table)


def _row(agent, reached, collision, violation_steps, steps, goal, qp=0, rate=0.0, iso=0):
    return {"agent": agent, "reached": reached, "collision": collision, "violation_steps": violation_steps,
            "steps": steps, "final_goal_distance": goal, "qp_infeasible_steps": qp, "intervention_rate": rate,
            "iso_violation_steps": iso}


def test_pooled_rows_count_episodes_and_steps():
    rows = [_row("a", True, False, 0, 100, 0.01, rate=0.5), _row("a", False, True, 10, 50, 2.0, qp=5, iso=3),
            _row("b", False, False, 0, 300, 4.0)]
    a, b = pooled_table.pooled_rows(rows)
    assert a["agent"] == "a" and a["episodes"] == 2 and a["success"] == 0.5 and a["collision"] == 0.5
    assert a["violation"] == 0.5 and a["steps below D_min / steps"] == pytest.approx(10 / 150)
    assert a["median final goal distance (m)"] == pytest.approx(1.005) and a["mean episode steps"] == 75
    assert a["intervention"] == pytest.approx(50 / 150) and a["QP infeasible / steps"] == pytest.approx(5 / 150)
    assert a["ISO/TS 15066 violation"] == 0.5 and b["success"] == 0.0
    table = pooled_table.markdown([a, b])
    assert table.count("\n") == 3 and "| a | 2 | 0.50 |" in table


def test_unknown_agent_is_named():
    with pytest.raises(ValueError, match="'c'"):
        pooled_table.pooled_rows([_row("a", True, False, 0, 1, 0.0)], ["c"])
