"""evaluate.py checks every argument before it starts a worker: one ``evaluate.py: error:`` line, exit status 2.

And :func:`cbf_gym.rollout.parse_seeds`, which reads ``--seeds``.
"""

from __future__ import annotations

import re

import pytest

import evaluate
from cbf_gym.rollout import parse_seeds
from cbf_gym.scenarios import TEST_SEEDS, TRAIN_SEEDS


def test_parse_seeds_reads_every_form():
    assert parse_seeds("7") == [7]
    assert parse_seeds(" 0, 3 ,9") == [0, 3, 9]
    assert parse_seeds("2-5") == [2, 3, 4, 5]
    assert parse_seeds("4-4,1") == [4, 1]
    assert parse_seeds("test:3") == list(TEST_SEEDS)[:3]
    assert parse_seeds("train:2") == list(TRAIN_SEEDS)[:2]


@pytest.mark.parametrize("text, message", [
    ("abc", r"seeds 'abc': 'abc' is not a seed"),
    ("1,x", r"seeds '1,x': 'x' is not a seed"),
    ("-3", r"'-3' is not a seed"),  # seeds are non-negative
    ("1.5", r"'1.5' is not a seed"),
    ("5-2", r"seeds '5-2': the range '5-2' runs backwards"),
    ("test:abc", r"seeds 'test:abc': the N of test:N must be a positive integer, got 'abc'"),
    ("test:0", r"positive integer, got '0'"),
    ("dev:3", r"unknown seed range 'dev'"),
    (" , ", r"no seeds in ','"),
])
def test_parse_seeds_names_the_bad_text(text, message):
    with pytest.raises(ValueError, match=message):
        parse_seeds(text)


@pytest.fixture
def no_workers(monkeypatch):
    """Fail the test if evaluate.py reaches its episodes (a worker would start there)."""
    def run_jobs(*args, **kwargs):
        raise AssertionError("evaluate.py started its episodes with a bad argument")

    monkeypatch.setattr(evaluate, "run_jobs", run_jobs)


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "abc"], r"--seeds: seeds 'abc': 'abc' is not a seed"),
    (["--seeds", "5-2"], r"--seeds: seeds '5-2': the range '5-2' runs backwards"),
    (["--agents", "nosuch"], r"--agents: unknown agent 'nosuch'"),
    (["--agents", "paper,nosuch"], r"--agents: unknown agent 'nosuch'"),
    (["--agents", "sb3:/missing.zip"], r"--agents: .*/missing\.zip"),
    (["--agents", " , "], r"--agents ' , ': no agent name"),
    (["--scenario", "nosuch"], r"--scenario 'nosuch': known scenarios: .*paper"),
    (["--max-steps", "-5"], r"--max-steps must be a positive number of steps, got -5"),
    (["--max-steps", "0"], r"--max-steps must be a positive number of steps, got 0"),
])
def test_a_bad_argument_is_one_error_line_and_exit_status_2(no_workers, tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as stop:
        evaluate.main(["--agents", "paper", "--out", str(tmp_path / "out"), "--no-progress", *argv])
    assert stop.value.code == 2
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if not line.startswith(("usage:", " "))]
    assert len(errors) == 1 and errors[0].startswith("evaluate.py: error: "), captured.err
    assert re.search(message, errors[0]), errors[0]
    assert "Traceback" not in captured.err
    assert not (tmp_path / "out").exists()  # nothing written either
