"""The run's start: the embedded Ray starts while the world model and V-turn table load."""

from __future__ import annotations

import threading

import pytest
from wlplan.engine import runner
from wlplan.engine.job import parse_job
from wlplan.models.errors import InputError

JOB = {"model": "oracle", "horizon": 1, "sweep": [{"piles": [0], "strategies": ["greedy"]}]}


def test_a_table_failing_to_load_while_ray_starts_takes_its_ray_down_and_writes_nothing(
        tmp_path, monkeypatch):
    import ray

    if ray.is_initialized():  # another module's Ray in this process: not this test's case
        ray.shutdown()
    loaded_in = []

    def broken_table(*args, **kwargs):
        loaded_in.append(threading.current_thread() is threading.main_thread())
        raise InputError("V-turn table unreadable")

    monkeypatch.setattr(runner, "vturn_table_for", broken_table)
    with pytest.raises(InputError, match="V-turn table unreadable"):
        runner.run_job(parse_job(JOB), tmp_path / "out", workers=1, progress=False)
    assert loaded_in == [False]  # loaded beside Ray's start, not before it
    assert not ray.is_initialized()  # the Ray this run started went with it
    assert not (tmp_path / "out").exists()  # nothing written


def test_a_folder_with_results_to_reuse_loads_before_deciding_on_ray(tmp_path, monkeypatch):
    loaded_in = []

    def broken_table(*args, **kwargs):
        loaded_in.append(threading.current_thread() is threading.main_thread())
        raise InputError("V-turn table unreadable")

    monkeypatch.setattr(runner, "vturn_table_for", broken_table)
    label = parse_job(JOB).searches[0].label
    (tmp_path / "out" / label).mkdir(parents=True, exist_ok=True)
    (tmp_path / "out" / label / "results.json").write_text("{}")
    with pytest.raises(InputError, match="V-turn table unreadable"):
        runner.run_job(parse_job(JOB), tmp_path / "out", workers=1, progress=False)
    assert loaded_in == [True]  # a rerun that may reuse everything starts no Ray up front
