"""wlplan run's job checks found in review: labels that collide, outputs in the way, the
horizon's bound, and which earlier runs job.json keeps."""

import json

import numpy as np
import pytest
from wlplan.engine.job import parse_job
from wlplan.engine.runner import run_job
from wlplan.engine.search import MAX_HORIZON, check_search
from wlplan.models.errors import InputError
from wlplan.models.pile import reference_pile
from wlplan.models.world_model import OracleWorldModel

MODEL = OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))
TINY = {"model": "oracle", "horizon": 1, "sweep": [{"piles": [0], "strategies": ["greedy"]}]}


def test_two_pile_files_of_one_name_are_refused(tmp_path):
    for d, seed in (("a", 0), ("b", 3)):
        (tmp_path / d).mkdir()
        np.save(tmp_path / d / "p.npy", reference_pile(seed).z)
    job = {"horizon": 1, "sweep": [{"piles": [{"path": "a/p.npy"}, {"path": "b/p.npy"}],
                                    "strategies": ["greedy"]}]}
    with pytest.raises(InputError, match="would share the results folder p/N1/greedy-d1"):
        parse_job(job, base=tmp_path)
    # the same file twice is the same search: it runs once
    same = {"horizon": 1, "sweep": [{"piles": [{"path": "a/p.npy"}, {"path": "a/p.npy"}]}]}
    assert len(parse_job(same, base=tmp_path).searches) == 1


def test_array_on_a_npy_pile_is_refused(tmp_path):
    np.save(tmp_path / "p.npy", reference_pile(0).z)
    with pytest.raises(InputError, match="leave out array"):
        parse_job({"sweep": [{"piles": [{"path": "p.npy", "array": "x"}]}]}, base=tmp_path)


def test_a_site_other_than_the_reference_one_is_in_the_label():
    ref = parse_job(TINY).searches[0].label
    other = parse_job({**TINY, "receiver": [-11.0, -3.0, 330.0],
                       "region": [-4.0, 8.0, 0.0, 6.0]}).searches[0]
    assert ref == "seed-0/N1/greedy-d1"
    assert other.label == "seed-0/N1/greedy-d1-recv-11_-3_-30-region-4_8_0_6"
    assert other.receiver[2] == pytest.approx(np.radians(-30.0))  # 330° wrapped


def test_horizon_is_bounded():
    check_search("greedy", 1, MAX_HORIZON)
    with pytest.raises(InputError, match="more than 1000 loading cycles"):
        check_search("greedy", 1, MAX_HORIZON + 1)
    with pytest.raises(InputError, match="more than 1000"):
        parse_job({**TINY, "horizon": 10**11})


@pytest.mark.parametrize("where, make, message", [
    ("job.json", "dir", "job.json exists and is a folder"),
    ("job.toml", "dir", "job.toml exists and is a folder"),
    ("cache.zarr", "file", "cache.zarr exists and is not a folder"),
    ("vturn_cache", "file", "vturn_cache exists and is not a folder"),
    ("seed-0", "file", "seed-0 exists and is not a folder"),
    ("seed-0/N1/greedy-d1", "file", "greedy-d1 exists and is not a folder"),
    ("seed-0/N1/greedy-d1/results.json", "dir", "results.json exists and is a folder"),
])
def test_outputs_in_the_way_are_refused_before_any_work(tmp_path, where, make, message):
    p = tmp_path / "out" / where
    p.parent.mkdir(parents=True, exist_ok=True)
    p.mkdir() if make == "dir" else p.write_text("x")
    before = sorted(str(q.relative_to(tmp_path)) for q in tmp_path.rglob("*"))
    with pytest.raises(InputError, match=message):
        run_job(parse_job(TINY), tmp_path / "out", workers=0, model=MODEL, progress=False)
    assert sorted(str(q.relative_to(tmp_path)) for q in tmp_path.rglob("*")) == before


def test_job_json_keeps_the_runs_whose_results_are_still_there(tmp_path):
    out = tmp_path / "out"
    run_job(parse_job(TINY), out, workers=0, model=MODEL, progress=False)
    first = json.loads((out / "job.json").read_text())
    # another job into the same OUT: the first job's result is still there, so is its run
    other = {**TINY, "sweep": [{"piles": [1], "strategies": ["greedy"]}]}
    run_job(parse_job(other), out, workers=0, model=MODEL, progress=False)
    second = json.loads((out / "job.json").read_text())
    assert second["previous_runs"] == [first]
    # the first job again with --fresh rewrites its one result: the run that wrote the
    # other job's result stays, the first run's record is not needed any more
    run_job(parse_job(TINY), out, workers=0, model=MODEL, progress=False, reuse=False)
    third = json.loads((out / "job.json").read_text())
    assert [r["searches"] for r in third["previous_runs"]] == [second["searches"]]


def test_the_results_folder_holds_the_job_file_that_reruns_it(tmp_path):
    """OUT/job.toml is the job as run, its pile paths absolute: run from anywhere, it plans
    the same searches to the same results."""
    from wlplan.engine.job import job_file_text, load_job
    from wlplan.models.pile import reference_pile

    (tmp_path / "jobs").mkdir()
    np.save(tmp_path / "jobs" / "mine.npy", reference_pile(2).z)
    (tmp_path / "jobs" / "j.toml").write_text(
        'model = "oracle"\nhorizon = 1\n[[sweep]]\npiles = [0, {path = "mine.npy"}]\n'
        'strategies = ["greedy", "nominal"]\n')
    job = load_job(tmp_path / "jobs" / "j.toml")
    first = run_job(job, tmp_path / "out", workers=0, model=MODEL, progress=False)
    saved = tmp_path / "out" / "job.toml"
    assert saved.read_text() == job_file_text(job)
    again = load_job(saved)
    assert again.name == "j" and [s.label for s in again.searches] == list(first)
    assert str(tmp_path / "jobs" / "mine.npy") in saved.read_text()
    rerun = run_job(again, tmp_path / "elsewhere", workers=0, model=MODEL, progress=False)
    assert [r.cycles for r in rerun.values()] == [r.cycles for r in first.values()]
