"""The distributed engine against the serial search: same plans, cache, faults, bad jobs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from wlplan.engine import coordinator as coord_mod
from wlplan.engine.cache import StateCache, state_hash
from wlplan.engine.evaluators import SerialEvaluator, run
from wlplan.engine.job import parse_job
from wlplan.engine.results import PLOT_FILES
from wlplan.engine.runner import run_job
from wlplan.engine.search import plan
from wlplan.models.pile import reference_pile
from wlplan.models.vturn_table import VTurnTable
from wlplan.models.world_model import OracleWorldModel
from wlplan.workers import backends

from tests.cli import ENV, wlplan, wlplan_process

# The simulator as world model, with two candidate actions: exact and cheap (~16 ms/prediction).
MODEL = OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5], [0.4, 0.5, 0.5, 0.0]]))
JOB = {"model": "oracle", "horizon": 2,
       "sweep": [{"piles": [0, 3], "strategies": ["greedy", "tree"], "depths": [2]}]}


@pytest.fixture(scope="module")
def table():
    return VTurnTable.open_or_build(progress=False)


@pytest.fixture(scope="module")
def serial(table):
    """Every search of JOB planned by the serial evaluator: the reference answers."""
    out = {}
    for spec in parse_job(JOB).searches:
        ev = SerialEvaluator(MODEL, table)
        hf = spec.pile.load()
        out[spec.label] = run(plan(hf, strategy=spec.strategy, depth=spec.depth,
                                   horizon=spec.horizon,
                                   settings=spec.evaluation()), ev)
    return out


@pytest.fixture(scope="module")
def ray_two_cpus():
    from wlplan.workers.pool import init_ray

    init_ray(workers=2)
    yield
    import ray

    ray.shutdown()


def assert_same_plans(records, serial):
    assert set(records) == set(serial)
    for label, rec in records.items():
        ref = serial[label].cycles
        assert len(rec.cycles) == len(ref)
        for c, r in zip(rec.cycles, ref, strict=True):
            assert np.allclose(c.dig_pose.rad(), r.pose, atol=1e-9, rtol=0)
            assert list(c.a_load) == r.a_load.tolist()
            got = [c.predicted.load.M_kg, c.predicted.load.T_s, c.predicted.load.W_J]
            assert np.allclose(got, r.load, rtol=1e-6, atol=0)
            assert c.q == pytest.approx(r.q, rel=1e-6)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """(folder, records) of JOB run once in this process: the finished job the rerun tests
    start from (each on a copy of the folder)."""
    out = tmp_path_factory.mktemp("finished") / "out"
    return out, run_job(parse_job(JOB), out, workers=0, model=MODEL, progress=False)


def _copy(finished, to: Path):
    import shutil

    shutil.copytree(finished[0], to)
    return finished[1]


def test_in_process_engine_equals_serial(finished, serial):
    records = finished[1]
    assert_same_plans(records, serial)
    # Shared subtrees across searches and cycles are computed once.
    req = sum(r.predictions.requested for r in records.values())
    comp = sum(r.predictions.computed for r in records.values())
    assert comp < req


@pytest.mark.parametrize("workers", [1, 2])
def test_ray_engine_equals_serial(tmp_path, serial, finished, ray_two_cpus, workers):
    records = run_job(parse_job(JOB), tmp_path, workers=workers, model=MODEL, progress=False,
                      schedule="rounds")
    assert_same_plans(records, serial)
    summary = json.loads((tmp_path / "job.json").read_text())
    info = summary["workers"]
    assert len(info) == workers and all(w["calls"] > 0 for w in info)
    # the workers' CPU while evaluating, and the coordinator's over the job graph
    assert all(0 < w["cpu_s"] <= w["busy_s"] * 1.05 + 0.05 for w in info)
    assert 0 < summary["driver_cpu_s"]
    # The searches ran as two groups with alternating rounds; the greedy and tree searches
    # of a pile share its first evaluation, which the later group took from the earlier
    # one's round in flight: every entry was still computed once, as in one process.
    assert summary["shared_in_flight"] > 0
    local = finished[1]  # the same job in one process
    for what in ("predictions", "expansions"):
        assert (sum(getattr(r, what).computed for r in records.values())
                == sum(getattr(r, what).computed for r in local.values()))
    # Executed on the workers (engine.finish): what one process executes.
    for label, rec in records.items():
        assert [c.executed for c in rec.cycles] == [c.executed for c in local[label].cycles]


@pytest.mark.parametrize("workers", [1, 2])
def test_whole_piles_on_the_workers_equal_serial(tmp_path, serial, finished, ray_two_cpus,
                                                 workers):
    """``--schedule piles``: each worker plans whole piles against the job's store; the
    plans are the serial evaluator's, every entry is computed once (the two piles share
    none), and what the workers computed is in the store for a rerun."""
    records = run_job(parse_job(JOB), tmp_path, workers=workers, model=MODEL, progress=False,
                      schedule="piles")
    assert_same_plans(records, serial)
    summary = json.loads((tmp_path / "job.json").read_text())
    info = summary["workers"]
    local = finished[1]
    computed = sum(r.predictions.computed for r in records.values())
    assert computed == sum(r.predictions.computed for r in local.values())
    assert sum(w["rows"] for w in info) == computed
    assert all(0 < w["cpu_s"] <= w["busy_s"] * 1.05 + 0.05 for w in info)
    # one call each for all its piles, besides the batches it computed for a busy peer
    assert [w["calls"] - w.get("assists", 0) for w in info] == [1] * workers
    assert summary["cache"]["writes"] > 0 and summary["rounds"] > 0
    again = run_job(parse_job(JOB), tmp_path, workers=workers, model=MODEL, progress=False,
                    schedule="piles", reuse=False)
    assert sum(r.predictions.computed for r in again.values()) == 0  # all from the store
    assert_same_plans(again, serial)
    assert json.loads((tmp_path / "job.json").read_text())["cache"]["hits_disk"] > 0


def _same_cycles(got: dict, ref: dict) -> None:
    assert set(got) == set(ref)
    for label, rec in got.items():
        assert len(rec.cycles) == len(ref[label].cycles)
        for c, r in zip(rec.cycles, ref[label].cycles, strict=True):
            # batches cut otherwise than in one process: float32 rounding, not decisions
            assert np.allclose(c.dig_pose.rad(), r.dig_pose.rad(), atol=1e-9, rtol=0)
            assert np.allclose(c.a_load, r.a_load, atol=1e-5, rtol=0)
            assert c.q == pytest.approx(r.q, rel=1e-6)


def test_a_worker_out_of_piles_computes_a_share_of_the_last_ones(tmp_path, ray_two_cpus):
    """One deep search on one pile, three greedy ones on the others: the worker that plans
    the three finishes first and then computes batches of the deep search's rounds
    (workers.backends.AssistedBackend), with the plans and counts of one process."""
    # the deep search has several times the work of the three greedy ones together, so
    # the worker that plans those rests while the deep one still has seconds to go
    job = parse_job({"model": "oracle", "horizon": 3,
                     "sweep": [{"piles": [0], "strategies": ["tree"], "depths": [3],
                                "horizon": [4]},
                               {"piles": [1, 2, 3], "strategies": ["greedy"]}]})
    local = run_job(job, tmp_path / "local", workers=0, model=MODEL, progress=False)
    records = run_job(job, tmp_path / "piles", workers=2, model=MODEL, progress=False,
                      schedule="piles")
    _same_cycles(records, local)
    computed = sum(r.predictions.computed for r in records.values())
    assert computed == sum(r.predictions.computed for r in local.values())
    info = json.loads((tmp_path / "piles" / "job.json").read_text())["workers"]
    assert sum(w["rows"] for w in info) == computed  # each prediction counted where computed
    helper = max(info, key=lambda w: w.get("assists", 0))
    assert helper.get("assists", 0) > 0 and helper["calls"] == 1 + helper["assists"], info


def test_assisted_backend_computes_a_failed_peers_share_itself(table, ray_two_cpus):
    """A round's batch pairs dealt over this process and a peer give what this process
    alone gives; a peer that is dead is reported lost and its share computed here."""
    import ray
    from wlplan.workers.actor import EvaluationWorker

    settings = parse_job(JOB).searches[0].evaluation()
    roots = [reference_pile(s) for s in (0, 3, 5, 6)]
    evals = [([roots[0], roots[1]], settings), ([roots[2], roots[3]], settings)]
    alone = backends.LocalBackend(MODEL, table)
    want = [rows for _, rows, _ in alone.gather(alone.submit(evals, []))]
    peer = EvaluationWorker.remote(MODEL, table, 1, False)
    for dead in (False, True):
        if dead:
            ray.kill(peer, no_restart=True)
        lost = []
        b = backends.AssistedBackend(MODEL, table, state_key=state_hash,
                                     helpers=lambda: [(1, peer)], lost=lost.append, me=0)
        b.end_round()
        assert len(b) == 2
        got = dict((k, rows) for k, rows, _ in b.gather(b.submit(evals, [])))
        assert [[r.tolist() for r in got[k]] for k in (0, 1)] == [
            [r.tolist() for r in rows] for rows in want]
        assert (lost, b.assisted) == (([1], 0) if dead else ([], 1))
        assert b.rows == sum(len(r) for r in (want[0] if not dead else want[0] + want[1]))


def test_a_worker_that_dies_planning_piles_costs_time_not_results(tmp_path, serial, table,
                                                                  ray_two_cpus):
    import ray
    from wlplan.engine.shards import Shards
    from wlplan.workers.pool import WorkerPool

    pool = WorkerPool(MODEL, table, workers=2)
    pid_before = pool.info()[0]["pid"]
    specs = parse_job(JOB).searches
    piles = {s.pile: s.pile.load() for s in specs}
    killed = []

    def kill_once(_n):  # the first report of progress: both workers are mid-call
        if not killed:
            killed.append(1)
            ray.kill(pool.actors[0], no_restart=False)  # Ray restarts it

    done = Shards(pool, StateCache(tmp_path / "cache.zarr"), every_s=0.0).run(
        specs, piles, kill_once)
    pid_after = pool.info()[0]["pid"]
    pool.shutdown()
    assert killed and pid_after != pid_before  # Ray ran the call again
    assert set(done) == {s.label for s in specs}
    for label, (result, _) in done.items():
        ref = serial[label]
        assert [c.pose.tolist() for c in result.cycles] == [c.pose.tolist() for c in ref.cycles]


def test_schedule_and_window(tmp_path):
    from wlplan.engine.shards import schedule_for, window_for
    from wlplan.models.errors import InputError

    # at least five piles at once, or a worker's whole share; half of a large job
    assert [window_for(n, 2) for n in (40, 20, 10, 4, 3, 2, 0)] == [10, 5, 5, 2, 2, 1, 1]
    assert window_for(10, 1) == 5 and window_for(3, 1) == 3
    auto = dict(schedule="auto", local=True)
    assert schedule_for(**auto, n_piles=4, workers=2) == "piles"
    assert schedule_for(**auto, n_piles=3, workers=2) == "rounds"  # a worker would idle
    assert schedule_for(**auto, n_piles=1, workers=1) == "piles"
    assert schedule_for("auto", n_piles=20, workers=2, local=False) == "rounds"  # a cluster
    assert schedule_for("rounds", n_piles=20, workers=2, local=True) == "rounds"
    with pytest.raises(InputError, match="cluster"):
        schedule_for("piles", n_piles=20, workers=2, local=False)
    with pytest.raises(InputError, match="--schedule"):
        schedule_for("tiles", n_piles=20, workers=2, local=True)
    with pytest.raises(InputError, match="--workers 0 has none"):  # before anything is written
        run_job(parse_job(JOB), tmp_path / "out", workers=0, model=MODEL, progress=False,
                schedule="piles")
    assert not (tmp_path / "out").exists()


def _same_finish(records, out, want, want_out):
    """Each search of ``records`` (written to ``out``) executed and drawn as in ``want``
    (written to ``want_out``): the same executed cycles and PNG bytes."""
    for label, rec in records.items():
        assert [c.executed for c in rec.cycles] == [c.executed for c in want[label].cycles]
        for name in PLOT_FILES:
            png = (out / label / name).read_bytes()
            assert png.startswith(b"\x89PNG") and len(png) > 10_000, (label, name)
            assert png == (want_out / label / name).read_bytes(), (label, name)


def test_plans_executed_and_drawn_on_the_workers_are_the_drivers(tmp_path, ray_two_cpus):
    job = {"model": "oracle", "horizon": 2, "plots": True,
           "sweep": [{"piles": [0], "strategies": ["greedy", "tree"], "depths": [2]}]}
    here = run_job(parse_job(job), tmp_path / "here", workers=0, model=MODEL, progress=False)
    there = run_job(parse_job(job), tmp_path / "ray", workers=2, model=MODEL, progress=False)
    _same_finish(there, tmp_path / "ray", here, tmp_path / "here")
    phases = json.loads((tmp_path / "ray" / "job.json").read_text())["phases"]
    assert phases["plots_s"] > 0 and phases["execution_s"] > 0
    # without plots a closed-loop search (executed as it planned) stays in the driver,
    # beside open-loop ones replayed on the workers
    job = {"model": "oracle", "horizon": 2,
           "sweep": [{"piles": [0], "strategies": ["greedy"], "closed_loop": [False, True]}]}
    here = run_job(parse_job(job), tmp_path / "here2", workers=0, model=MODEL, progress=False)
    there = run_job(parse_job(job), tmp_path / "ray2", workers=2, model=MODEL, progress=False)
    assert list(there) == list(here) and len(there) == 2
    for label, rec in there.items():
        assert [c.executed for c in rec.cycles] == [c.executed for c in here[label].cycles]


def _aside_call(serial) -> tuple:
    """finish's arguments after the model and the V-turn table, for JOB's first search."""
    spec = parse_job(JOB).searches[0]
    return (spec.pile.load(), spec, serial[spec.label], None, {}, False)


def _hand_over(side, label: str, table, call: tuple) -> None:
    """Send search ``label`` to the aside ``side`` and wait until its process has it."""
    import time

    side.send(label, table, call)
    t0 = time.monotonic()
    while label in side.queued and time.monotonic() - t0 < 120:
        time.sleep(0.05)


def test_an_aside_process_finishes_what_this_process_plans_the_same(tmp_path, serial, table):
    """run_job(aside=True): each search planned here is executed and drawn in a second
    process once planned, or taken back here where that process has not started on it:
    the same records and PNG bytes as without the aside."""
    from wlplan.engine.finish import Aside, finish
    from wlplan.models.errors import InputError

    job = {"model": "oracle", "horizon": 2, "plots": True,
           "sweep": [{"piles": [0], "strategies": ["nominal", "greedy", "tree"], "depths": [2]}]}
    here = run_job(parse_job(job), tmp_path / "here", workers=0, model=MODEL, progress=False)
    there = run_job(parse_job(job), tmp_path / "aside", workers=0, model=MODEL, progress=False,
                    aside=True)
    assert list(there) == list(here) and len(there) == 3
    _same_finish(there, tmp_path / "aside", here, tmp_path / "here")
    summary = json.loads((tmp_path / "aside" / "job.json").read_text())
    assert 0 <= summary.get("finished_aside", 0) <= 3
    with pytest.raises(InputError, match="aside"):  # Ray workers finish their own
        run_job(parse_job(job), tmp_path / "no", workers=2, model=MODEL, progress=False,
                aside=True)
    assert not (tmp_path / "no").exists()

    # the aside alone: an answer from its process, then one computed here once it died
    call = _aside_call(serial)
    side = Aside()
    try:
        _hand_over(side, "a", table, call)
        fin = side.take("a")
        assert side.answered == 1 and len(fin.executed) == 2

        def numbers(f):
            return np.array([np.r_[e.load, e.vturn] for e in f.executed])

        assert np.array_equal(numbers(fin), numbers(finish(None, table, *call)))
        for process in list(side._pool._processes.values()):
            process.kill()
            process.join()
        side.send("b", table, call)
        assert np.array_equal(numbers(side.take("b")), numbers(fin)) and side.answered == 1
    finally:
        side.close()


def test_an_aside_that_answered_everything_is_ended_at_close(serial, table):
    """Aside.close: a process with no search left in it is ended (SIGTERM), not waited for
    through its interpreter's exit, and it is gone when close returns."""
    import signal

    from wlplan.engine.finish import Aside

    side = Aside()
    try:
        _hand_over(side, "a", table, _aside_call(serial))
        side.take("a")
        processes = list(side._pool._processes.values())
    finally:
        side.close()
    assert side.answered == 1 and len(processes) == 1
    assert not processes[0].is_alive() and processes[0].exitcode == -signal.SIGTERM


def test_a_system_without_an_aside_process_finishes_here(tmp_path, monkeypatch, caplog):
    from wlplan.engine import runner

    def refused():
        raise OSError(38, "Function not implemented")  # no /dev/shm semaphores, say

    monkeypatch.setattr(runner, "Aside", refused)
    job = {"model": "oracle", "horizon": 1, "sweep": [{"piles": [0], "strategies": ["greedy"]}]}
    recs = run_job(parse_job(job), tmp_path / "out", workers=0, model=MODEL, progress=False,
                   aside=True)
    assert len(recs) == 1 and "no aside process" in caplog.text
    assert "finished_aside" not in json.loads((tmp_path / "out" / "job.json").read_text())


def test_finish_drops_the_executed_piles_only_when_nothing_writes_them(serial, table):
    from wlplan.engine.finish import finish

    # with plots the piles are drawn (the PNG test above); without, only save_piles keeps them
    for save_piles in (False, True):
        spec = parse_job({**JOB, "save_piles": save_piles}).searches[0]
        plan_ = serial[spec.label]
        fin = finish(MODEL, table, spec.pile.load(), spec, plan_, None, {}, False)
        assert fin.pngs is None and len(fin.executed) == len(plan_.cycles) == 2
        assert all((e.after is not None) == save_piles for e in fin.executed)
        assert all(e.load[0] > 0 for e in fin.executed)


def test_rerun_computes_nothing_and_gives_the_same_results(tmp_path, finished):
    first = _copy(finished, tmp_path / "a")
    # a new results folder on the first run's cache: every search is replayed from it
    again = run_job(parse_job(JOB), tmp_path / "b", workers=0, model=MODEL, progress=False,
                    cache_path=tmp_path / "a" / "cache.zarr")
    assert all(r.predictions.computed == 0 for r in again.values())
    assert all(r.expansions.computed == 0 for r in again.values())
    for label in first:
        assert first[label].cycles == again[label].cycles
    assert json.loads((tmp_path / "b" / "job.json").read_text())["reused_searches"] == 0


def test_rerun_in_place_reuses_finished_searches(tmp_path, serial, finished):
    first = _copy(finished, tmp_path / "out")
    tmp_path = tmp_path / "out"
    job1 = json.loads((tmp_path / "job.json").read_text())
    again = run_job(parse_job(JOB), tmp_path, workers=0, model=MODEL, progress=False)
    assert again == first  # read back from results.json as they were written
    job2 = json.loads((tmp_path / "job.json").read_text())
    assert job2["reused_searches"] == len(first) and job2["rounds"] == 0
    assert job2["computed_this_run"] == {"predictions": 0, "expansions": 0}
    assert job2["cache"]["misses"] == job2["cache"]["hits_memory"] == 0
    assert job2["previous_runs"][0]["wall_clock_s"] == job1["wall_clock_s"]
    # --fresh replays them, from the cache
    fresh = run_job(parse_job(JOB), tmp_path, workers=0, model=MODEL, progress=False,
                    reuse=False)
    assert_same_plans(fresh, serial)
    assert all(r.predictions.computed == 0 for r in fresh.values())
    assert "previous_runs" not in json.loads((tmp_path / "job.json").read_text())


def test_rerun_runs_again_what_changed_or_is_damaged(tmp_path, serial, finished):
    first = _copy(finished, tmp_path / "out")
    tmp_path = tmp_path / "out"
    damaged, gone = sorted(first)[:2]
    (tmp_path / damaged / "results.json").write_text('{"cycles": [')
    (tmp_path / gone / "piles.zarr").rename(tmp_path / "moved.zarr")
    again = run_job(parse_job(JOB), tmp_path, workers=0, model=MODEL, progress=False)
    assert json.loads((tmp_path / "job.json").read_text())["reused_searches"] == len(first) - 2
    assert_same_plans(again, serial)
    assert json.loads((tmp_path / damaged / "results.json").read_text())["cycles"]
    # another world model: same labels, other searches; nothing is reused
    other = OracleWorldModel(actions=MODEL.actions[:1])
    run_job(parse_job(JOB), tmp_path, workers=0, model=other, progress=False)
    assert json.loads((tmp_path / "job.json").read_text())["reused_searches"] == 0


def test_corrupt_cache_entry_is_detected_and_recomputed(tmp_path, serial, finished):
    _copy(finished, tmp_path / "out")
    tmp_path = tmp_path / "out"
    chunks = sorted(p for p in (tmp_path / "cache.zarr" / "evals").glob("*/c/**/*")
                    if p.is_file())
    chunks[0].write_bytes(b"\x00garbage" * 8)
    child = sorted(p for p in (tmp_path / "cache.zarr" / "children").glob("*/c/**/*")
                   if p.is_file())
    child[0].write_bytes(child[0].read_bytes()[:-7] + b"1234567")
    again = run_job(parse_job(JOB), tmp_path, workers=0, model=MODEL, progress=False,
                    reuse=False)  # replay through the damaged cache
    stats = json.loads((tmp_path / "job.json").read_text())["cache"]
    assert stats["corrupt"] >= 2
    assert sum(r.predictions.computed for r in again.values()) > 0
    assert_same_plans(again, serial)


def test_interrupted_job_resumes_from_the_cache(tmp_path, serial, finished, monkeypatch):
    full = finished[1]  # what the job computes in one uninterrupted run
    full_computed = sum(r.predictions.computed for r in full.values())
    calls = {"n": 0}
    original = backends.LocalBackend.evaluate

    def dying(self, batches):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # the run is killed here
        return original(self, batches)

    monkeypatch.setattr(backends.LocalBackend, "evaluate", dying)
    with pytest.raises(KeyboardInterrupt):
        run_job(parse_job(JOB), tmp_path / "run", workers=0, model=MODEL, progress=False)
    # the stopped run's time is recorded, for the resumed run to chain
    stopped = json.loads((tmp_path / "run" / "job.json").read_text())
    assert stopped["interrupted"] is True and stopped["rounds"] >= 1
    assert stopped["total_wall_clock_s"] >= stopped["wall_clock_s"] > 0
    assert stopped["searches"] == [s.label for s in parse_job(JOB).searches]
    assert stopped["cache"]["writes"] > 0  # the first round's answers, kept for the rerun
    monkeypatch.setattr(backends.LocalBackend, "evaluate", original)
    resumed = run_job(parse_job(JOB), tmp_path / "run", workers=0, model=MODEL, progress=False)
    computed = sum(r.predictions.computed for r in resumed.values())
    assert 0 < computed < full_computed
    assert_same_plans(resumed, serial)
    summary = json.loads((tmp_path / "run" / "job.json").read_text())
    assert "interrupted" not in summary
    assert summary["previous_runs"] == [stopped]


def test_interrupted_job_of_whole_piles_resumes_from_the_store(tmp_path, serial, finished,
                                                              ray_two_cpus, monkeypatch):
    """A Ctrl-C once the first pile is planned: the worker wrote that pile's answers to
    the job's store before it sent its plans, so the rerun computes at most the other
    pile's."""
    from wlplan.engine import shards
    from wlplan.workers.pool import WorkerPool

    original = WorkerPool.stream_dealt

    def dying(self, *args):
        for w, item in original(self, *args):
            if item[0] == "pile":
                raise KeyboardInterrupt  # one worker, one pile at a time: the next just begun
            yield w, item

    monkeypatch.setattr(shards, "window_for", lambda n, workers: 1)  # (two piles: 2)
    monkeypatch.setattr(WorkerPool, "stream_dealt", dying)
    with pytest.raises(KeyboardInterrupt):
        run_job(parse_job(JOB), tmp_path / "run", workers=1, model=MODEL, progress=False,
                schedule="piles")
    stopped = json.loads((tmp_path / "run" / "job.json").read_text())
    assert stopped["interrupted"] is True
    monkeypatch.setattr(WorkerPool, "stream_dealt", original)
    resumed = run_job(parse_job(JOB), tmp_path / "run", workers=1, model=MODEL,
                      progress=False, schedule="piles")
    assert_same_plans(resumed, serial)
    by_pile = {}
    for label, rec in finished[1].items():
        by_pile.setdefault(label.split("/")[0], 0)
        by_pile[label.split("/")[0]] += rec.predictions.computed
    computed = sum(r.predictions.computed for r in resumed.values())
    # the first pile's all from the store; of the other, what the worker had not planned
    # when Ray stopped it (it goes on until then: on a fast machine, all of it)
    assert computed <= max(by_pile.values()) < sum(by_pile.values())
    assert json.loads((tmp_path / "run" / "job.json").read_text())["previous_runs"] == [stopped]


def test_killed_worker_is_restarted_and_the_job_finishes(tmp_path, serial, table, ray_two_cpus):
    import ray
    from wlplan.workers.pool import WorkerPool

    pool = WorkerPool(MODEL, table, workers=2)
    pid_before = pool.info()[0]["pid"]
    backend = backends.RayBackend(pool, state_hash)
    rounds = {"n": 0}
    original = backend.submit

    def kill_then_submit(evals, expands):
        rounds["n"] += 1
        if rounds["n"] == 2:
            ray.kill(pool.actors[0], no_restart=False)  # dies mid-job; Ray restarts it
        return original(evals, expands)

    backend.submit = kill_then_submit
    c = coord_mod.Coordinator(backend, model_id=MODEL.identity, vturn_id=table.param_hash,
                              cache=StateCache(None))
    specs = parse_job(JOB).searches
    done = c.run({s.label: plan(s.pile.load(), strategy=s.strategy, depth=s.depth,
                                horizon=s.horizon, settings=s.evaluation())
                  for s in specs})
    pid_after = pool.info()[0]["pid"]
    pool.shutdown()
    assert rounds["n"] >= 2
    assert pid_after != pid_before  # the actor really died and was restarted
    # the restarted worker held none of the states it was sent before: told so, the
    # coordinator sent them again (workers.states)
    assert pool.resent >= 1
    for label, (result, _) in done.items():
        ref = serial[label]
        assert [c.pose.tolist() for c in result.cycles] == [c.pose.tolist() for c in ref.cycles]


def test_memory_cache_is_bounded_and_gives_back_exact_states():
    hf = reference_pile(0)
    cache = StateCache(None, memory_bytes=hf.z.nbytes)
    states = [hf.with_z(hf.z + np.float32(0.001 * i)) for i in range(30)]
    for i, s in enumerate(states):
        cache.put_child(f"{i:064x}", s)
    # Once full, states are held compressed (a map is mostly flat ground), so one raw
    # state's budget holds several, but never more than the budget allows.
    assert 1 < len(cache) < 30 and cache.memory_size <= hf.z.nbytes
    kept = [i for i in range(30) if cache.get_child(f"{i:064x}", hf) is not None]
    assert kept == list(range(30 - len(kept), 30))  # least recently used went first
    for i in kept:
        assert np.array_equal(cache.get_child(f"{i:064x}", hf).z, states[i].z)


@pytest.mark.parametrize(
    "text, message",
    [
        ('model = "oracle"\nbogus = 1\n', "unknown key(s) bogus"),
        ('model = "oracle"\nhorizon = "15"\n', "horizon must be integers"),
        ('model = "oracle"\nhorizon = 5\n[[sweep]]\nstrategies = ["tree"]\ndepths = [6]\n',
         "exceeds the horizon"),
        ('model = "oracle"\n[[sweep]]\npiles = [{path = "missing.npy"}]\n', "not found"),
        ('model = "oracle"\n[[sweep]]\nstrategies = ["fast"]\n', "unknown strategy"),
        ('model = "oracle"\nweights = [1, 2]\n', "weights must be a list of 3"),
        ('model = "oracle"\nreceiver = [0.0, 5.0, 0.0]\n', "inside the pile"),
        ("model = \n", "not valid TOML"),
        # given but empty or zero is an error, never silently the default
        ('model = "oracle"\nhorizon = 0\n', "horizon N must be a positive integer, got 0"),
        ('model = "oracle"\nhorizon = []\n', "horizon is empty"),
        ('model = "oracle"\n[[sweep]]\nstrategies = []\n', "strategies is empty"),
        ('model = "oracle"\n[[sweep]]\nstrategies = ["tree"]\ndepths = 0\n',
         "depth d must be a positive integer"),
        ('model = "oracle"\nweights = []\n', "weights must be a list of 3"),
        ('model = "oracle"\n[[sweep]]\npiles = [-1]\n', "pile seeds must be >= 0"),
    ],
)
def test_bad_job_files_fail_before_any_work(tmp_path, text, message):
    (tmp_path / "job.toml").write_text(text)
    r = wlplan("run", "job.toml", "--out", "out", "--workers", "0", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_unreachable_address_is_a_clear_error(tmp_path):
    # A receiver off the shipped table's: the check must come before building its table
    # into OUT/vturn_cache (minutes, and files left behind).
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n'
                                       'receiver = [-12.0, -3.5, -30.0]\n')
    r = wlplan("run", "job.toml", "--out", "out", "--address", "127.0.0.1:9", cwd=tmp_path)
    assert r.returncode == 2 and "cannot reach a Ray cluster" in r.stderr
    assert not Path(tmp_path / "out").exists()


def test_ray_address_from_the_environment_is_checked_like_address(tmp_path):
    """Inside a Ray job (the supervisor sets RAY_ADDRESS and the job config) RAY_ADDRESS
    stands for --address; one nobody listens on fails at once (Ray itself would retry for
    minutes, on this host's network address)."""
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    r = wlplan("run", "job.toml", "--out", "out", cwd=tmp_path, RAY_ADDRESS="127.0.0.1:9",
               RAY_JOB_CONFIG_JSON_ENV_VAR="{}")
    assert r.returncode == 2 and "cannot reach a Ray cluster at '127.0.0.1:9'" in r.stderr
    assert not Path(tmp_path / "out").exists()


def test_a_leftover_ray_address_outside_a_ray_job_runs_embedded(tmp_path, monkeypatch,
                                                              ray_two_cpus):
    """RAY_ADDRESS exported in a shell (the dashboard URL, for `ray job submit`) does not
    turn a plain local run into a join: it says so and runs on its own Ray."""
    from wlplan.engine import runner

    addresses, real = [], runner.run_job

    def spy(*args, **kw):
        addresses.append(kw["address"])
        return real(*args, **kw)

    monkeypatch.setattr(runner, "run_job", spy)
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    r = wlplan("run", "job.toml", "--out", "out", "--workers", "1", "--quiet", cwd=tmp_path,
               RAY_ADDRESS="http://127.0.0.1:9")
    assert r.returncode == 0, r.stderr
    assert "not a Ray job: starting an embedded Ray" in r.stderr
    assert addresses == [None]  # no join: the embedded Ray
    assert len(json.loads((tmp_path / "out" / "job.json").read_text())["workers"]) == 1


def test_more_workers_than_cores_is_a_clear_error(tmp_path):
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    n = (os.cpu_count() or 1) + 1
    r = wlplan("run", "job.toml", "--out", "out", "--workers", str(n), cwd=tmp_path)
    assert r.returncode == 2 and f"--workers {n} is more than this machine's" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "out").exists()


def test_a_damaged_or_foreign_cache_store_is_refused_untouched(tmp_path):
    """--cache pointing at a store whose root is damaged, or at a Zarr store that is not a
    cache (a pile store), fails before any work and changes nothing in it."""
    import zarr

    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    damaged = tmp_path / "damaged.zarr"
    damaged.mkdir()
    (damaged / "zarr.json").write_text("{not json")
    r = wlplan("run", "job.toml", "--out", "out", "--cache", "damaged.zarr", "--workers", "0",
               cwd=tmp_path)
    assert r.returncode == 2 and "state cache" in r.stderr and "is damaged" in r.stderr
    assert (damaged / "zarr.json").read_text() == "{not json"
    foreign = zarr.open_group(str(tmp_path / "piles.zarr"), mode="w")
    foreign.create_array("pile", shape=(2, 2), dtype="f4")
    before = (tmp_path / "piles.zarr" / "zarr.json").read_text()
    r = wlplan("run", "job.toml", "--out", "out", "--cache", "piles.zarr", "--workers", "0",
               cwd=tmp_path)
    assert r.returncode == 2 and "is not a wlplan state cache" in r.stderr
    assert (tmp_path / "piles.zarr" / "zarr.json").read_text() == before
    assert not (tmp_path / "out").exists()
    r = wlplan("cache", "piles.zarr", "--prune-mb", "0", cwd=tmp_path)
    assert r.returncode == 2 and "not a wlplan cache" in r.stderr


def test_an_address_where_no_ray_head_answers_fails_within_the_timeout(tmp_path):
    """Something listens on the port but it is not Ray: a clear error after
    WLPLAN_CONNECT_TIMEOUT_S, not a hang (ray.init alone retries for minutes)."""
    import socket
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    port = server.getsockname()[1]
    accepted = []
    threading.Thread(target=lambda: [accepted.append(server.accept()) for _ in range(8)],
                     daemon=True).start()
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    try:  # a process of its own: the connect thread it gives up on stays behind
        r = wlplan_process("run", "job.toml", "--out", "out", "--address", f"127.0.0.1:{port}",
                           cwd=tmp_path, WLPLAN_CONNECT_TIMEOUT_S="1")
    finally:
        server.close()
    assert r.returncode == 2 and "no Ray cluster answered" in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_search_that_runs_out_of_pile_stops_alone(tmp_path):
    """One search of a job running out of dig candidates does not lose the others: they
    finish and are written, the job fails naming the search, and a rerun reuses them."""
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = [1, 40]\n'
                                       'region = [0.0, 0.6, 0.0, 6.0]\n')
    r = wlplan("run", "job.toml", "--out", "out", "--workers", "0", "--quiet", cwd=tmp_path)
    assert r.returncode == 2 and "1 of 2 search(es) stopped" in r.stderr
    assert "seed-0/N40/greedy-d1-region0_0.6_0_6: no dig candidates left" in r.stderr
    label = "greedy-d1-region0_0.6_0_6"  # a dig region other than the reference one
    assert (tmp_path / "out" / "seed-0" / "N1" / label / "results.json").exists()
    assert not (tmp_path / "out" / "seed-0" / "N40").exists()
    summary = json.loads((tmp_path / "out" / "job.json").read_text())
    assert list(summary["failed"]) == ["seed-0/N40/greedy-d1-region0_0.6_0_6"]
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = [1]\n'
                                       'region = [0.0, 0.6, 0.0, 6.0]\n')
    r = wlplan("run", "job.toml", "--out", "out", "--workers", "0", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "out" / "job.json").read_text())["reused_searches"] == 1


def _proc_start(pid: int) -> tuple[str, str] | None:
    """(state, start time) of process ``pid`` from /proc; None once it is gone. The start
    time tells a reused pid from the process it once was."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], fields[19]  # stat fields 3 (state) and 22 (starttime)


def _descendants(root: int) -> dict[int, str]:
    """{pid: start time} of every process whose parent chain leads to ``root`` (Ray's GCS,
    raylet, agents and, below the raylet, its workers)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = {}, list(children.get(root, []))
    while todo:
        pid = todo.pop()
        if (info := _proc_start(pid)) is not None:
            out[pid] = info[1]
        todo += children.get(pid, [])
    return out


def _survivors(procs: dict[int, str]) -> dict[int, str]:
    """Those of ``procs`` still running: same pid and start time, not a zombie (an orphan
    that exited but that this container's init has not reaped yet is gone)."""
    alive = {}
    for pid, start in procs.items():
        info = _proc_start(pid)
        if info is not None and info[1] == start and info[0] not in "ZX":
            try:
                alive[pid] = Path(f"/proc/{pid}/comm").read_text().strip()
            except OSError:  # gone since
                continue
    return alive


def _collect(fd: int, chunks: list) -> None:
    """Append what ``fd`` gives to ``chunks`` until EOF (a reader thread: the pipe never
    fills, and the test can look at what came so far without blocking on it)."""
    while chunk := os.read(fd, 4096):
        chunks.append(chunk)


def test_sigterm_stops_a_run_with_one_line_and_a_resumable_state(tmp_path):
    """SIGTERM (a scheduler stopping the job) ends the run like Ctrl-C: exit 143, one
    line, no Ray processes left (the pool's shutdown ran), and a rerun finishes."""
    import re
    import signal
    import threading
    import time

    (tmp_path / "job.toml").write_text(
        'model = "neural"\nhorizon = 5\n[[sweep]]\npiles = [0, 1]\n'
        'strategies = ["greedy", "tree"]\ndepths = [4]\n')
    env = dict(os.environ, **ENV)
    # Not --quiet: the progress bar on stderr says when cycles are being computed.
    proc = subprocess.Popen([sys.executable, "-m", "wlplan.engine.cli", "run", "job.toml", "--out",
                             "out", "--workers", "1"], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err_chunks: list[bytes] = []
    reader = threading.Thread(target=_collect, args=(proc.stderr.fileno(), err_chunks),
                              daemon=True)
    reader.start()
    seen: dict[int, str] = {}  # every process below the CLI while it ran
    try:
        # One cycle done (the bar at k/20, k >= 1): Ray and the worker are up, the job is
        # mid-way (it takes ~3 s here, the first cycle ~0.3 s) and the cache holds answers.
        done_one = re.compile(rb"\| *[1-9][0-9]*/20 \[")
        deadline = time.monotonic() + 180
        while not done_one.search(b"".join(err_chunks)):
            assert proc.poll() is None, b"".join(err_chunks).decode(errors="replace")
            assert time.monotonic() < deadline, "no cycle finished within 180 s"
            seen.update(_descendants(proc.pid))
            time.sleep(0.05)
        seen.update(_descendants(proc.pid))
        assert any(_proc_start(pid) for pid in seen), "no Ray process seen below the CLI"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
        reader.join(timeout=30)
        err = b"".join(err_chunks).decode(errors="replace")
        assert proc.returncode == 143, err
        assert err.strip().splitlines()[-1] == "wlplan run: terminated"
        assert "SIGTERM received" not in err  # Ray's C++ handler did not take over
        # Nothing the run started outlives it; a few seconds' grace for processes that
        # were told to stop and are on their way out.
        deadline = time.monotonic() + 20
        while (left := _survivors(seen)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not left, f"left running after the CLI exited: {left}"
        stopped = json.loads((tmp_path / "out" / "job.json").read_text())
        assert stopped["interrupted"] is True  # what the rerun resumes from is recorded
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in _survivors(seen):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.stderr.close()
    # resumed from what the stopped run cached (in this process: no Ray needed for that)
    r = wlplan("run", "job.toml", "--out", "out", "--quiet", "--workers", "0", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "out" / "job.json").read_text())["previous_runs"][-1][
        "interrupted"] is True


class _Workers:
    """A backend of ``n`` workers, for the batch arithmetic alone."""

    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n


@pytest.mark.parametrize(("n_items", "per", "workers", "sizes"), [
    (150, 64, 2, [38, 38, 38, 36]),  # not 64, 64, 22: no worker holds the last batch alone
    (35, 17, 2, [9, 9, 9, 8]),
    (20, 17, 2, [10, 10]),
    (3, 17, 2, [2, 1]),
    (1, 17, 2, [1]),
    (150, 64, 1, [64, 64, 22]),  # one worker keeps the largest batches
    (10, 17, 3, [4, 4, 2]),
])
def test_batches_are_dealt_evenly_over_the_workers(n_items, per, workers, sizes):
    c = coord_mod.Coordinator(_Workers(workers), model_id="m", vturn_id="v", batch_rows=per)
    step = c._batches(n_items, 1.0)
    got = [min(step, n_items - i) for i in range(0, n_items, step)]
    assert got == sizes
    assert max(got) <= per


def _sleep_then_pid(model, vturn, seconds):
    import time

    time.sleep(seconds)
    return os.getpid()


def _in_order(landed) -> list:
    """The results ``WorkerPool.as_completed`` yields, back in the order of the calls."""
    return [result for _, result in sorted(landed, key=lambda x: x[0])]


def test_a_batch_goes_to_the_worker_with_the_least_work_in_flight(ray_two_cpus, table):
    from wlplan.workers.pool import WorkerPool

    pool = WorkerPool(MODEL, table, workers=2)
    try:
        big = pool.submit("call", _sleep_then_pid, 1.5, cost=10)
        small = [pool.submit("call", _sleep_then_pid, 0.0, cost=1) for _ in range(3)]
        pid_big, *pids = _in_order(pool.as_completed([big, *small]))
        # the three small ones all queue behind nothing, on the other worker
        assert len(set(pids)) == 1 and pids[0] != pid_big
        # with nothing in flight, the next in turn takes the next call
        a, b = _in_order(pool.as_completed([pool.submit("call", _sleep_then_pid, 0.3, cost=1)
                                            for _ in range(2)]))
        assert a != b
        assert pool._load == {0: 0.0, 1: 0.0} and not pool._owed
    finally:
        pool.shutdown()


def test_a_batch_answer_travels_as_one_array_and_comes_back_the_same_in_copies():
    from wlplan.workers import evaluation

    rng = np.random.default_rng(2)
    rows = [rng.normal(size=(n, 14)) for n in (3, 0, 5)]
    packed = evaluation.pack_rows(rows)
    back = evaluation.unpack_rows(packed)
    assert [r.shape for r in back] == [(3, 14), (0, 14), (5, 14)]
    assert all(np.array_equal(a, b) for a, b in zip(rows, back, strict=True))
    # each state's answer is its own array: a cached one must not pin the batch's
    # array, which may live in Ray's object store
    assert not any(np.shares_memory(b, packed[0]) for b in back)
    patches = [(1, 3, 4, 7, rng.uniform(0, 2, (2, 3)).astype(np.float32), ("h1", "c1")),
               (0, 0, 0, 0, np.zeros((0, 0), np.float32), ("h2", "c2"))]
    packed = evaluation.pack_patches(patches)
    got = evaluation.unpack_patches(packed)
    for a, b in zip(patches, got, strict=True):
        assert a[:4] == b[:4] and a[5] == b[5] and np.array_equal(a[4], b[4])
        assert not np.shares_memory(b[4], packed[1])


def test_each_worker_holds_what_it_was_sent_and_is_sent_it_again_as_hashes(
        ray_two_cpus, table):
    """A worker keeps the states of its calls (workers.states): the coordinator's record
    of each worker's states is what the worker holds, and a state sent before costs
    its hash, not its map."""
    from wlplan.models.candidates import Settings
    from wlplan.workers.pool import WorkerPool

    settings = Settings()
    hfs = [reference_pile(s) for s in range(3)]
    pool = WorkerPool(MODEL, table, workers=2)
    try:
        backend = backends.RayBackend(pool, state_hash)
        first = list(backend.gather(backend.submit([(hfs[:2], settings), (hfs[2:], settings)],
                                                   [])))
        held = {i: set(p._held) for i, p in pool._packers.items()}
        assert sorted(len(v) for v in held.values()) == [1, 2]
        assert sorted(w["held"] for w in pool.info()) == [1, 2]
        sizes = []
        for i in held:  # the same states again, each batch to the worker holding it
            payload, evicted, reset = pool._packers[i].pack(
                [h for h in hfs if state_hash(h) in held[i]])
            sizes.append(len(payload))
        assert max(sizes) < 1_000
        again = list(backend.gather(backend.submit([(hfs[:2], settings), (hfs[2:], settings)],
                                                   [])))
        by_k = {k: rows for k, rows, _ in first}
        for k, rows, _ in again:
            assert all(np.array_equal(a, b) for a, b in zip(rows, by_k[k], strict=True))
    finally:
        pool.shutdown()


def test_a_round_sends_one_call_per_pair_of_batches_and_answers_as_in_process(
        ray_two_cpus, table):
    """A round's k-th evaluation batch and k-th expansion batch travel in one Ray call
    (RayBackend.submit): two of each on two workers are two calls, not four, and every
    answer is the in-process one, rows and children bit for bit."""
    from wlplan.models.candidates import Candidates, Settings
    from wlplan.workers.pool import WorkerPool

    settings = Settings()
    hfs = [reference_pile(s) for s in range(3)]
    local = backends.LocalBackend(MODEL, table)
    cands = [Candidates.from_rows(r) for r in local.evaluate([(hfs, settings)])[0]]
    evals = [(hfs[:2], settings), (hfs[2:], settings)]
    expands = [([hfs[0], hfs[1]], np.stack([c.poses[0] for c in cands[:2]]),
                np.stack([c.a_load[0] for c in cands[:2]])),
               ([hfs[2]], cands[2].poses[:1], cands[2].a_load[:1])]

    def answers(backend, evals, expands):  # gather yields (k, rows, children) as calls land
        rows, kids = {}, {}
        for k, r, c in backend.gather(backend.submit(evals, expands)):
            assert (r is not None) == (k < len(evals)) and (c is not None) == (k < len(expands))
            rows.update({k: r} if r is not None else {})
            kids.update({k: c} if c is not None else {})
        assert sorted(rows) == list(range(len(evals))) and sorted(kids) == list(range(len(expands)))
        return [rows[k] for k in sorted(rows)], [kids[k] for k in sorted(kids)]

    want_rows, want_kids = answers(local, evals, expands)
    pool = WorkerPool(MODEL, table, workers=2)
    try:
        ray_backend = backends.RayBackend(pool, state_hash)
        rows, kids = answers(ray_backend, evals, expands)
        assert sum(w["calls"] for w in pool.info()) == 2
        # a round of one kind only: one call per batch, the other part absent
        only_rows, no_kids = answers(ray_backend, evals[:1], [])
        assert sum(w["calls"] for w in pool.info()) == 3 and no_kids == []
    finally:
        pool.shutdown()
    for got, want in ((rows, want_rows), (only_rows, want_rows[:1])):
        assert [[r.tolist() for r in b] for b in got] == [[r.tolist() for r in b] for b in want]
    assert [[(k.r0, k.c0, k.box.tolist()) for k in b] for b in kids] == \
        [[(k.r0, k.c0, k.box.tolist()) for k in b] for b in want_kids]
    assert all(np.array_equal(k.state.z, w.state.z) and state_hash(k.state) == state_hash(w.state)
               for b, wb in zip(kids, want_kids, strict=True)
               for k, w in zip(b, wb, strict=True))


def test_a_coordinator_with_workers_plans_with_the_shipped_networks_without_torch(tmp_path):
    """With Ray workers the coordinator only schedules: it names the shipped networks by
    their identity (models.neural_files) and the workers load them, so it never imports
    torch; its plan is the one this process makes with the networks loaded here."""
    job = {"model": "neural", "horizon": 2,
           "sweep": [{"piles": [0], "strategies": ["greedy"]}]}
    code = ("import json, sys\n"
            "from wlplan.engine.job import parse_job\n"
            "from wlplan.engine.runner import run_job\n"
            f"run_job(parse_job({job!r}), sys.argv[1], workers=1, progress=False)\n"
            "print(json.dumps({'torch': 'torch' in sys.modules}))\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "ray")], env=ENV,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[-1]) == {"torch": False}
    here = run_job(parse_job(job), tmp_path / "here", workers=0, progress=False)
    (label,) = here
    there = json.loads((tmp_path / "ray" / label / "results.json").read_text())
    mine = json.loads((tmp_path / "here" / label / "results.json").read_text())
    assert there["world_model"] == mine["world_model"] == here[label].world_model
    assert there["cycles"] == mine["cycles"] and len(mine["cycles"]) == 2


def test_a_worker_holding_other_weights_than_the_jobs_fails_in_one_line(ray_two_cpus, table):
    """A node whose installation ships other weights than the job names refuses them at
    start-up, and the pool ends with that reason as one line."""
    from wlplan.models.errors import InputError
    from wlplan.models.neural_files import NeuralModelHandle
    from wlplan.workers.pool import WorkerPool

    with pytest.raises(InputError) as err:
        WorkerPool(NeuralModelHandle("neural-0000000000000000"), table, workers=1)
    msg = str(err.value)
    assert msg.startswith("a worker failed to start: RuntimeError: this node's shipped")
    assert "neural-0000000000000000" in msg and "\n" not in msg
