import json
import os
import subprocess
import sys

import pytest

from tests.cli import wlplan, wlplan_process

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_dataset_train_eval_model_round_trip(tmp_path):
    """Each of the three commands once in a process of its own (their smoke test)."""
    data, weights = tmp_path / "d.zarr", tmp_path / "w"
    r = wlplan_process("dataset", "--samples", "48", "--per-pile", "12", "--seed", "3",
                       "--quiet", "--out", str(data))
    assert r.returncode == 0, r.stderr
    assert "48 loadings at 3 poses × 5 actions on 4 piles" in r.stdout
    r = wlplan("dataset", "--samples", "48", "--per-pile", "12", "--seed", "3", "--quiet",
               "--out", str(data))  # in this process: the resume only
    assert r.returncode == 0 and "0 piles computed now" in r.stdout  # resumed: nothing to do
    # one torch thread: two on a shared 2-core machine thrash (10 s against 4)
    r = wlplan_process("train", "--data", str(data), "--out", str(weights), "--epochs-psi",
                       "1", "--epochs-phi", "1", "--threads", "1", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "psi relative error" in r.stdout
    assert {p.name for p in weights.iterdir()} == {"phi.pt", "psi.pt", "world_model.json",
                                                 "train_log.json"}
    r = wlplan_process("eval-model", "--samples", "6", "--seed", "2", "--rollout", "2",
                       "--json", "--weights", str(weights))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["accuracy"]["n"] == 6 and len(out["rollout"]["steps"]) == 2
    act = out["optimal_action"]
    # six samples at five actions a pose, ten samples a pile: two poses
    assert act["n"] == 2 and (act["beats_initial"] * 2) == pytest.approx(
        round(act["beats_initial"] * 2))  # a share of the two poses
    assert 0.0 <= act["ceiling_beats_initial"] <= 1.0
    assert act["not_worse"] >= act["beats_initial"]  # beating implies not worse


def test_eval_model_prints_a_table():
    """The table shows the numbers the same command gives as JSON (same seed, same draws)."""
    r = wlplan("eval-model", "--samples", "4", "--rollout", "0")
    assert r.returncode == 0, r.stderr
    j = wlplan("eval-model", "--samples", "4", "--rollout", "0", "--json")
    assert j.returncode == 0, j.stderr
    out = json.loads(j.stdout)
    e = out["accuracy"]["psi_rel_error"]
    assert f"M {e['M']:.2%}   T {e['T']:.2%}   W {e['W']:.2%}" in r.stdout
    act = out["optimal_action"]
    assert f"on {act['beats_initial']:.0%} of {act['n']} poses" in r.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["dataset", "--samples", "10", "--out", "d.txt"], ".zarr"),
        (["dataset", "--samples", "0", "--out", "d.zarr"], "at least 1"),
        (["train", "--data", "missing.zarr", "--out", "w"], "not found"),
        (["eval-model", "--samples", "0"], ">= 1"),
        (["eval-model", "--samples", "2", "--weights", "nowhere"], "not found"),
        (["eval-model", "--samples", "1000", "--per-pile", "1"], "at most 999 fresh piles"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, message, tmp_path):
    r = wlplan(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_world_model_benchmark_runs(tmp_path):
    r = subprocess.run(
        [sys.executable, os.path.join(ROOT, "benchmarks", "bench_world_model.py"), "--tiny",
         "--compare", os.path.join(ROOT, "models", "weights")],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert "ms/candidate" in r.stdout
    # the same model on both sides changes the same area
    area = [line for line in r.stdout.splitlines() if line.startswith("area an expansion")]
    assert len(area) == 1
    a, b = (float(w) for w in area[0].replace("m²", " ").split() if w[0].isdigit() and "." in w)
    assert a == b > 0
    assert "check: batched == one at a time (actions, costs to 1e-5): True; phi batched" \
        " == one at a time (heights to 1e-5 m): True" in r.stdout


def test_dataset_on_evaluation_piles_warns(tmp_path):
    r = wlplan("dataset", "--samples", "2", "--per-pile", "1", "--first-pile", "8",
               "--out", "d.zarr", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "warning: pile seeds 8..9 are kept for evaluation" in r.stderr


def test_eval_model_shows_progress_unless_quiet():
    r = wlplan("eval-model", "--samples", "2", "--rollout", "1")
    assert r.returncode == 0, r.stderr
    assert "action check" in r.stderr and "rollout" in r.stderr
    q = wlplan("eval-model", "--samples", "2", "--rollout", "1", "--quiet")
    assert q.returncode == 0 and "action check" not in q.stderr
    assert q.stdout == r.stdout  # the bars go to stderr only


def test_eval_model_json_has_no_nan():
    """A mean over no changed cells is NaN; --json writes null there (strict JSON)."""
    from wlplan.engine.commands.eval_model import _nan_to_none

    got = _nan_to_none({"a": float("nan"), "b": [1.0, float("nan")], "c": {"d": 2}})
    assert json.dumps(got, allow_nan=False) == '{"a": null, "b": [1.0, null], "c": {"d": 2}}'
