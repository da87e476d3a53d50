import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.cli import ENV, wlplan, wlplan_process


def test_simulate_json_balances_volume():
    r = wlplan_process("simulate", "--seed", "0", "--candidate", "3", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    v = out["volume_m3"]
    assert abs(v["pile_before"] - v["pile_after"] - v["bucket"]) < 1e-6
    assert out["mass_kg"] == pytest.approx(v["bucket"] * 1727.0)


def test_simulate_prints_a_table():
    """The table shows the simulator's own answer for that pose and action."""
    import math

    from wlplan.models.pile import reference_pile
    from wlplan.models.simulator import simulate

    r = wlplan("simulate", "--dig", "0", "1.2", "90", "--action", "0.5", "0.5", "0.5", "0.5")
    assert r.returncode == 0, r.stderr
    want = simulate(reference_pile(0), (0.0, 1.2, math.radians(90)), (0.5, 0.5, 0.5, 0.5))
    assert (f"M {want.mass / 1e3:.3f} t   T {want.time:.2f} s   W {want.work / 1e6:.3f} MJ"
            in r.stdout)
    assert f"bucket {want.volume:.4f} m3" in r.stdout and "balance" in r.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["simulate", "--dig", "100", "0", "90"], "off the map"),
        (["simulate", "--dig", "nan", "0", "90"], "finite"),
        (["simulate", "--action", "2", "0", "0", "0"], "[0, 1]"),
        (["simulate", "--candidate", "99"], "does not exist"),
        (["simulate", "--pile", "missing.npy"], "not found"),
        (["pile", "--out", "x.jpg"], ".png"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, message, tmp_path):
    r = wlplan(*args, cwd=tmp_path)
    assert r.returncode == 2
    assert message in r.stderr
    assert "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_bad_pile_files(tmp_path):
    np.save(tmp_path / "small.npy", np.zeros((10, 10)))
    bad = np.zeros((180, 320))
    bad[3, 3] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    r = wlplan("simulate", "--pile", str(tmp_path / "small.npy"))
    assert r.returncode == 2 and "shape (10, 10)" in r.stderr
    r = wlplan("simulate", "--pile", str(tmp_path / "nan.npy"))
    assert r.returncode == 2 and "non-finite" in r.stderr


def test_pile_renders_png(tmp_path):
    r = wlplan_process("pile", "--seed", "2", "--out", str(tmp_path / "p.png"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.usefixtures("unrendered_figures")  # the plots are plan's test's
def test_demo_runs_the_reference_scenario_as_one_job(tmp_path):
    # A short horizon with the simulator as world model keeps this quick; the real demo
    # (N = 15, shipped networks) is the README's first command.
    r = wlplan("demo", "--out", str(tmp_path / "demo"), "--cycles", "1", "--model", "oracle",
               "--workers", "0")
    assert r.returncode == 0, r.stderr
    for strategy in ("nominal", "max-loading", "greedy", "tree"):
        assert strategy in r.stdout
    recs = sorted((tmp_path / "demo").glob("seed-0/N1/*/results.json"))
    assert len(recs) == 4
    import json

    # where the end to end went (bench_demo.py prints it): in-process, no Ray parts
    phases = json.loads((tmp_path / "demo" / "job.json").read_text())["phases"]
    assert list(phases) == ["prepare_s", "job_graph_s", "execution_s", "plots_s", "writes_s"]
    assert all(v >= 0 for v in phases.values())
    # the rerun in a process of its own, as users run it (the command's smoke test)
    again = wlplan_process("demo", "--out", str(tmp_path / "demo"), "--cycles", "1", "--model",
                           "oracle", "--workers", "0")
    assert again.returncode == 0 and "4 of them finished earlier and reused" in again.stdout
    table = [line for line in r.stdout.splitlines() if "predicted" in line or "executed" in line]
    assert table and all(line in again.stdout for line in table)
    fresh = wlplan("demo", "--out", str(tmp_path / "demo"), "--cycles", "1", "--model",
                   "oracle", "--workers", "0", "--fresh")
    assert fresh.returncode == 0 and "reused" not in fresh.stdout


def test_simulator_benchmark_runs(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    r = subprocess.run(
        [sys.executable, os.path.join(root, "benchmarks", "bench_simulator.py"), "--loadings", "5"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "median" in r.stdout
    (check,) = [line for line in r.stdout.splitlines() if line.startswith("check: ")]
    # the script's own verdict: finite, conserved, plausible loads (see _check there)
    assert check.startswith("check: soil conserved in every loading") and check.endswith(": True")
    assert ": False" not in check


def test_the_command_exits_with_mains_code_and_waits_for_a_running_thread(tmp_path):
    # engine.cli.console leaves with os._exit after main, unless a non-daemon thread
    # still runs: then the ordinary exit waits for it
    marker = tmp_path / "thread-finished"
    code = f"""
import sys, threading, time
from pathlib import Path
from wlplan.engine import cli

def late():
    time.sleep(0.5)
    Path({str(marker)!r}).write_text("done")

if sys.argv[1] == "thread":
    threading.Thread(target=late).start()
sys.argv = ["wlplan", "run", {str(tmp_path / "missing.toml")!r}, "--out", {str(tmp_path / "o")!r}]
print("before", flush=False)
cli.console()
"""
    for mode in ("thread", "none"):
        marker.unlink(missing_ok=True)
        proc = subprocess.run([sys.executable, "-c", code, mode], capture_output=True,
                              text=True, timeout=120, env=dict(os.environ, **ENV))
        assert proc.returncode == 2, proc.stderr
        assert proc.stdout.strip() == "before"  # flushed on the quick exit too
        assert "job file not found" in proc.stderr
        assert marker.exists() == (mode == "thread")
