import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_floor_benchmark_checks_against_the_serial_evaluator(tmp_path):
    """--quick profiles a tiny search; its check compares with the serial evaluator, and a
    job.json's floor line reports the busiest worker's busy seconds and the job graph
    against the ideal of its computed predictions at this run's in-process figure."""
    from wlplan.engine.cache import CacheStats
    from wlplan.engine.records import Computed, JobSummary, Machine, Worker

    workers = tuple(Worker(node_id="n", pid=1, core=i, calls=1, rows=1, busy_s=busy,
                           fetch_s=0.0, model="m") for i, busy in enumerate((6.0, 8.0)))
    job = JobSummary(job="j", searches=("s",), wall_clock_s=10.0, reused_searches=0,
                     computed_this_run=Computed(1000, 0), rounds=1, cache=CacheStats(),
                     workers=workers, machine=Machine.here(), total_wall_clock_s=11.0)
    (tmp_path / "job.json").write_text(json.dumps(job.to_json()))
    # section 4 plans the job.toml beside it, cut to --own's piles, in one process
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n[[sweep]]\n'
                                       'piles = [0, 1]\nstrategies = ["greedy", "nominal"]\n')
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_floor.py"), "--quick",
                        "--job", str(tmp_path / "job.json"), "--own", "1"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "check: the first decision equals the serial evaluator's: True" in r.stdout
    assert "floor (busiest worker, no overhead) 8.0 s" in r.stdout
    assert "14.000 core-ms per computed prediction" in r.stdout
    assert "70% of the graph" in r.stdout
    # the ideal: 1000 computed predictions x this run's in-process ms / 2 workers
    ms = float(r.stdout.split("ideal = 1000 computed x ")[1].split(" ms")[0])
    ratio = float(r.stdout.split("job graph / ideal = ")[1].split()[0])
    assert ratio == pytest.approx(10.0 / (1000 * ms / 1e3 / 2), rel=5e-3)  # both printed rounded
    own = next(line for line in r.stdout.splitlines() if "its own work on piles 1" in line)
    assert "(2 searches, best of 1," in own
    computed, each, times = (float(own.split(x)[0].split()[-1].lstrip("x")) for x in (
        " computed predictions", " CPU-ms each", " of section 1's figure"))
    assert computed > 0 and each > 0
    assert times == pytest.approx(each / ms, rel=0.02)


def test_floor_benchmark_checks_a_model_change_through_the_baselines_weights():
    """Against 5eb9797 (the weights before ψ was resized) the decisions check runs this code
    with the baseline's weights, and the line names how many piles the new model changes."""
    have = subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", "5eb9797^{commit}"],
                          capture_output=True, check=False)
    if have.returncode != 0:
        pytest.skip("5eb9797 is not in this clone's history (a shallow clone)")
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_floor.py"), "--quick",
                        "--baseline", "5eb9797"], capture_output=True, text=True, timeout=600,
                       cwd=ROOT)
    assert "Traceback" not in r.stderr, r.stderr
    assert "the baseline's weights (neural-a1c0499a2b91b076) through this code:" in r.stdout
    assert "this model changes the plans of " in r.stdout
    assert ("check: with the baseline's weights every plan has the baseline's decisions "
            in r.stdout)
    line = next(s for s in r.stdout.splitlines() if s.startswith("check: with the baseline's"))
    assert line.endswith(": True"), r.stdout
