"""The study's analysis scripts (docs/study/discussion.md) run on small inputs."""

import importlib.util
import os

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _example(name: str):
    path = os.path.join(ROOT, "examples", f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_oracle_search_objective_is_its_cycles_sum_and_deterministic():
    mod = _example("oracle_lookahead")
    pile, strategy, objective, masses, _ = mod.search((0, "greedy", 1, 2))
    assert (pile, strategy, len(masses)) == (0, "greedy", 2)
    assert all(3.0 < m < 5.5 for m in masses)  # t: a fresh reference face with a0
    # the mass term alone of two cycles is 2 M0 / M per cycle; the rest is positive
    from wlplan.models.scenario import NORMALISATION

    assert objective > sum(2 * NORMALISATION.M0 / (1e3 * m) for m in masses)
    assert mod.search((0, "greedy", 1, 2))[2] == objective


def test_oracle_lookahead_prints_the_paired_gain(capsys):
    mod = _example("oracle_lookahead")
    assert mod.main(["--piles", "0", "--depth", "2", "--horizon", "2", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "tree d=2 over greedy:" in out and "of 1 piles" in out


def test_pile_range_parsing():
    mod = _example("oracle_lookahead")
    assert mod._piles("3") == [3] and mod._piles("0-2") == [0, 1, 2]
    with pytest.raises(ValueError):
        mod._piles("a-b")
    assert np.array_equal(mod._piles("10-12"), [10, 11, 12])


def test_plan_replay_reproduces_a_plan_and_its_first_prediction(tmp_path, capsys):
    """plan_replay: replayed in the simulator, a plan's masses are its recorded executed
    ones, and before the first loading both piles are the initial one, so ψ on each gives
    the plan's own first prediction; a missing record is a one-line error."""
    import json

    from tests.cli import wlplan_process

    r = wlplan_process("plan", "--seed", "0", "--strategy", "greedy", "--cycles", "2",
                       "--out", tmp_path / "plan")
    assert r.returncode == 0, r.stderr
    results = tmp_path / "plan" / "results.json"
    record = json.loads(results.read_text())
    mod = _example("plan_replay")
    from wlplan.models.neural import NeuralWorldModel

    rows = mod.replay(record, NeuralWorldModel.load())
    assert [row["cycle"] for row in rows] == [1, 2]
    for row, cycle in zip(rows, record["cycles"], strict=True):
        assert row["executed"] == pytest.approx(cycle["executed"]["load"]["M_kg"], rel=1e-6)
    first = rows[0]
    assert first["psi_on_sim"] == pytest.approx(first["psi_on_phi"], rel=1e-5)
    assert first["psi_on_sim"] == pytest.approx(first["planned"], rel=1e-4)
    assert first["volume_sim"] == pytest.approx(first["volume_phi"])
    assert mod.main([str(results), "--all"]) == 0
    out = capsys.readouterr().out
    assert "check: the replayed masses equal the recorded executed ones: True" in out
    assert mod.main([str(tmp_path / "missing.json")]) == 2
