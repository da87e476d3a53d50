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
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_floor.py"), "--quick",
                        "--job", str(tmp_path / "job.json")], capture_output=True, text=True,
                       timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "check: the first decision equals the serial evaluator's: True" in r.stdout
    assert "floor (busiest worker, no overhead) 8.0 s" in r.stdout
    assert "14.000 core-ms per computed prediction" in r.stdout
    assert "70% of the graph" in r.stdout
    # the ideal: 1000 computed predictions x this run's in-process ms / 2 workers
    ms = float(r.stdout.split("ideal = 1000 computed x ")[1].split(" ms")[0])
    ratio = float(r.stdout.split("job graph / ideal = ")[1].split()[0])
    assert ratio == pytest.approx(10.0 / (1000 * ms / 1e3 / 2), rel=5e-3)  # both printed rounded
