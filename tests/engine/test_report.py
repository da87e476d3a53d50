import json
import re

import numpy as np
import pytest
from wlplan.engine.job import parse_job
from wlplan.engine.report import write_report
from wlplan.engine.runner import run_job
from wlplan.models.errors import InputError
from wlplan.models.world_model import OracleWorldModel
from wlplan.workers import backends

from tests.cli import wlplan_process

MODEL = OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    job = {"model": "oracle", "horizon": 2, "sweep": [
        {"piles": [0, 1], "strategies": ["nominal", "max-loading", "greedy", "tree"],
         "depths": [1, 2]},
        {"piles": [0], "strategies": ["greedy"], "closed_loop": True},
        {"piles": [0], "strategies": ["greedy"], "weights": [2.0, 1.0, 4.0]},
    ]}
    run_job(parse_job(job), out, workers=0, model=MODEL, progress=False)
    return out


def test_report_numbers_come_from_the_results(results, tmp_path):
    """`wlplan report` as users run it (a process of its own: the command's smoke test)."""
    r = wlplan_process("report", results, "--out", tmp_path / "report")
    assert r.returncode == 0, r.stderr
    path = tmp_path / "report" / "report.md"
    assert r.stdout.strip() == f"wrote {path}"
    text = path.read_text()
    for title in ("Table 2", "Fig. 5", "Fig. 6", "Fig. 9", "open vs closed", "Weight sweep",
                  "Wall-clock"):
        assert title in text
    # The greedy executed mean load mass in Table 2 equals the mean over the JSON records.
    recs = [json.loads(p.read_text()) for p in results.glob("seed-*/N2/greedy-d1/results.json")]
    want = np.mean([r["totals"]["executed"]["load"]["M_kg"] for r in recs]) / 1e3
    row = re.search(r"\| greedy d=1 \| executed \| ([0-9.]+) \|", text)
    assert row and float(row.group(1)) == pytest.approx(want, abs=0.05)
    for png in ("depth_sweep.png", "predictions_per_cycle.png", "after5_greedy.png",
                "cycles_nominal.png", "dig_sequence_d1.png"):
        assert (tmp_path / "report" / "figures" / png).exists()


@pytest.mark.usefixtures("unrendered_figures")
def test_wall_clock_counts_the_runs_that_computed_reused_results(tmp_path):
    job = {"model": "oracle", "horizon": 1, "sweep": [{"piles": [0], "strategies": ["greedy"]}]}
    out = tmp_path / "run"
    run_job(parse_job(job), out, workers=0, model=MODEL, progress=False)
    first = json.loads((out / "job.json").read_text())["total_wall_clock_s"]
    run_job(parse_job(job), out, workers=0, model=MODEL, progress=False)  # reuses it
    rerun = json.loads((out / "job.json").read_text())
    assert rerun["reused_searches"] == 1
    text = write_report(out, tmp_path / "report").read_text()
    # the rerun computed nothing: the wall-clock is the first run's, the rerun is named apart
    wall = re.search(r"sum over the 1 run\(s\) of 1 job\(s\) that computed\): ([0-9.]+) s",
                     text)
    assert wall and float(wall.group(1)) == pytest.approx(first, abs=0.1)
    again = re.search(r"1 later run\(s\) reused every search and computed nothing "
                      r"\(([0-9.]+) s\)", text)
    assert again and float(again.group(1)) == pytest.approx(rerun["total_wall_clock_s"], abs=0.1)


@pytest.mark.usefixtures("unrendered_figures")
def test_wall_clock_counts_an_interrupted_run(tmp_path, monkeypatch):
    job = {"model": "oracle", "horizon": 2, "sweep": [{"piles": [0], "strategies": ["greedy"]}]}
    out = tmp_path / "run"
    original = backends.LocalBackend.evaluate
    calls = {"n": 0}

    def dying(self, batches):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return original(self, batches)

    monkeypatch.setattr(backends.LocalBackend, "evaluate", dying)
    with pytest.raises(KeyboardInterrupt):
        run_job(parse_job(job), out, workers=0, model=MODEL, progress=False)
    monkeypatch.setattr(backends.LocalBackend, "evaluate", original)
    run_job(parse_job(job), out, workers=0, model=MODEL, progress=False)
    summary = json.loads((out / "job.json").read_text())
    runs = [*summary["previous_runs"], summary]
    text = write_report(out, tmp_path / "report").read_text()
    wall = re.search(r"sum over the 2 run\(s\) of 1 job\(s\) that computed, 1 of them "
                     r"interrupted and resumed by the next\): ([0-9.]+) s", text)
    assert wall, text
    assert float(wall.group(1)) == pytest.approx(
        sum(r["total_wall_clock_s"] for r in runs), abs=0.1)


@pytest.mark.usefixtures("unrendered_figures")
def test_wall_clock_counts_a_copied_job_folder_once(tmp_path):
    """Records of a copied job folder are de-duplicated; its job.json must be too."""
    import shutil

    job = {"model": "oracle", "horizon": 1, "sweep": [{"piles": [0], "strategies": ["greedy"]}]}
    out = tmp_path / "results"
    run_job(parse_job(job), out / "run", workers=0, model=MODEL, progress=False)
    shutil.copytree(out / "run", out / "copy")
    wall = json.loads((out / "run" / "job.json").read_text())["total_wall_clock_s"]
    text = write_report(out, tmp_path / "report").read_text()
    m = re.search(r"sum over the 1 run\(s\) of 1 job\(s\) that computed\): ([0-9.]+) s", text)
    assert m, text
    assert float(m.group(1)) == pytest.approx(wall, abs=0.1)


@pytest.mark.usefixtures("unrendered_figures")
def test_wall_clock_against_the_ideal_from_bench_floors_figure(tmp_path):
    job = {"model": "oracle", "horizon": 1, "sweep": [{"piles": [0], "strategies": ["greedy"]}]}
    out = tmp_path / "run"
    run_job(parse_job(job), out, workers=0, model=MODEL, progress=False)
    summary = json.loads((out / "job.json").read_text())
    workers = len(summary["workers"]) or 1  # in-process: one core
    text = write_report(out, tmp_path / "r0").read_text()
    assert "against the ideal" not in text  # no floor.json: no line
    floor = {"ms_per_computed_prediction": 0.5, "machine": summary["machine"], "date": "d"}
    (out / "floor.json").write_text(json.dumps(floor))
    text = write_report(out, tmp_path / "r1").read_text()
    comp = summary["computed_this_run"]["predictions"]
    ideal = comp * 0.5e-3 / workers
    line = re.search(r"Job graph ([0-9.]+) s against the ideal of its (\d+) computed "
                     r"predictions at 0\.500 ms each .* on (\d+) cores: ([0-9.]+) s, ×([0-9.]+)\.",
                     text)
    assert line and int(line.group(2)) == comp and int(line.group(3)) == workers
    assert float(line.group(4)) == pytest.approx(ideal, abs=0.05)
    assert float(line.group(1)) == pytest.approx(summary["wall_clock_s"], abs=0.05)
    (out / "floor.json").write_text(json.dumps({**floor, "machine": {"cpu": "other"}}))
    assert "not comparable" in write_report(out, tmp_path / "r2").read_text()
    (out / "floor.json").write_text("{}")
    with pytest.raises(InputError, match="floor.json: not bench_floor's --json output"):
        write_report(out, tmp_path / "r3")
    assert not (tmp_path / "r3").exists()  # refused before any figure is drawn
