"""Every benchmark script runs once with a tiny budget, as users run it (a subprocess)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def bench(name, *args):
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *args],
                          capture_output=True, text=True, timeout=600, env=env)


def test_search_benchmark():
    r = bench("bench_search.py", "--model", "oracle", "--depths", "1", "2")
    assert r.returncode == 0, r.stderr
    rows = [line.split() for line in r.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert [row[0] for row in rows] == ["1", "2"]
    assert all(row[-1] == "True" for row in rows)  # serial and batched chose alike


@pytest.mark.slow
def test_engine_benchmark():
    r = bench("bench_engine.py", "--quick", "--model", "oracle")
    assert r.returncode == 0, r.stderr
    assert "serial evaluator" in r.stdout and "peak memory" in r.stdout
    # the script compares the engine's plans with the serial plan and exits 1 if they differ
    assert "check: every engine plan equals the serial plan" in r.stdout


def test_action_headroom_example(tmp_path):
    """The ceiling script of docs/world-model.md runs and reports shares in [0, 1]."""
    import json

    out = tmp_path / "headroom.json"
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "action_headroom.py"),
                        "--poses", "2", "--samples", "3", "--workers", "1", "--json", str(out)],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    got = json.loads(out.read_text())
    assert got["poses"] == 2 and got["samples"] == 3
    assert len(got["results"]) == 15  # 3 radii × (3 linear steps, quadratic, best sample)
    for v in got["results"].values():
        assert v["beats_initial"] in (0.0, 0.5, 1.0)  # a share of two poses
    assert "best sample R=0.05" in r.stdout  # the table printed


def test_action_headroom_executes_what_it_reports():
    """Per pose: the initial guess's cost is the simulator's, and a seed gives one answer."""
    import importlib.util

    import numpy as np

    from engine.commands.eval_model import _fresh
    from models.scenario import load_cost
    from models.simulator import A_LOAD_INITIAL, simulate

    spec = importlib.util.spec_from_file_location("headroom", ROOT / "examples" /
                                                  "action_headroom.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _, states = _fresh(1, 0, 10)
    hf, pose = states[0]
    first = mod._pose((0, hf, pose, 3, 0))
    assert first == mod._pose((0, hf, pose, 3, 0))
    r = simulate(hf, pose, np.asarray(A_LOAD_INITIAL))
    assert first["initial"] == float(load_cost(r.mass, r.time, r.work))
    assert all(np.isfinite(v) for v in first.values())
