"""The engine on a multi-node Ray cluster (loopback): work reaches every node, results match.

The cluster is ``cluster/local_cluster.py``: raylets of one CPU each on
127.0.0.1, so each actor must land on its own node. The pool waits for a
cluster's CPUs and grows onto a node that joins mid-job. The cluster files for
real machines (``ray up``, KubeRay) are checked for consistency here too.
"""

import copy
import importlib.util
import json
import os
import queue
import re
import secrets
import shlex
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml
from wlplan.engine.cli import build_parser, main
from wlplan.engine.job import load_job, parse_job
from wlplan.engine.runner import run_job
from wlplan.models.errors import InputError
from wlplan.models.world_model import OracleWorldModel
from wlplan.workers import pool as pool_mod

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "cluster" / "local_cluster.py"
# The simulator with one action: exact, and the cheapest model there is (~8 ms/prediction).
MODEL = OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))
JOB = {"model": "oracle", "horizon": 2, "save_piles": False,
       "sweep": [{"piles": [0], "strategies": ["greedy"]}]}
_CLOCKS = {"wall_clock_s", "wall_clock_s_job", "wall_s"}  # differ run to run, by design


def _local_cluster():
    spec = importlib.util.spec_from_file_location("local_cluster", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _token_file(tmp_path) -> Path:
    """A Ray auth token of this test's own (64 hex digits, as Ray makes them), for
    RAY_AUTH_TOKEN_PATH: the token-auth cluster then neither reads nor creates
    ~/.ray/auth_token in the real HOME."""
    path = tmp_path / "ray_auth_token"
    path.write_text(secrets.token_hex(32))
    path.chmod(0o600)
    return path


def _started_cluster(nodes: int, tmp_path):
    """A loopback cluster of ``nodes`` one-CPU raylets, with this test's own token."""
    import ray

    ray.shutdown()  # an embedded Ray left by another module would be joined instead
    lc = _local_cluster()
    # set before the cluster starts; the cluster's shutdown drops Ray's cached token while
    # it is still set, so the next Ray in this process reads the usual sources again
    with pytest.MonkeyPatch.context() as mp, lc.private_ray_tmpdir():
        mp.setenv("RAY_AUTH_TOKEN_PATH", str(_token_file(tmp_path)))
        c = lc.start_local_cluster(nodes=nodes, cpus_per_node=1)
        try:
            yield c
        finally:
            ray.shutdown()  # nothing Ray-initialised is left for the next test
            c.shutdown()


@pytest.fixture
def cluster(tmp_path):
    yield from _started_cluster(2, tmp_path)


@pytest.fixture(scope="class")
def one_node(tmp_path_factory):
    """A one-node cluster the tests of a class share (each start costs 7-18 s here)."""
    yield from _started_cluster(1, tmp_path_factory.mktemp("one_node"))


def assert_close(a, b, where="record"):
    """Equal structure and values; floats within 1e-6 relative; clocks skipped."""
    if isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a.keys() - _CLOCKS:
            assert_close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_close(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-6, abs=1e-9), where
    else:
        assert a == b, where


@pytest.mark.slow
def test_job_runs_on_both_nodes_and_matches_in_process(tmp_path, cluster):
    import ray

    local = run_job(parse_job(JOB), tmp_path / "local", workers=0, model=MODEL, progress=False)
    remote = run_job(parse_job(JOB), tmp_path / "cluster", workers=2, address=cluster.address,
                     model=MODEL, progress=False)
    workers = json.loads((tmp_path / "cluster" / "job.json").read_text())["workers"]
    nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
    assert len(nodes) == 2
    assert {w["node_id"] for w in workers} == nodes  # one actor per one-CPU node
    assert all(w["calls"] > 0 for w in workers), workers  # round robin reached both
    assert set(remote) == set(local)
    for label, rec in local.items():
        got = remote[label]
        poses = [c.dig_pose.rad() for c in got.cycles]
        want = [c.dig_pose.rad() for c in rec.cycles]
        assert np.allclose(poses, want, rtol=0, atol=1e-9)
        assert_close(got.to_json(), rec.to_json(), label)


@pytest.mark.slow
def test_cli_joins_the_script_cluster_and_the_script_stops_cleanly(tmp_path):
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0",
               # The driver too: without it Ray rewrites 127.0.0.1 to this host's LAN address.
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
               # cluster and driver share this token, not one in the real ~/.ray
               RAY_AUTH_TOKEN_PATH=str(_token_file(tmp_path)))
    err = (tmp_path / "cluster.err").open("w")
    proc = subprocess.Popen([sys.executable, str(SCRIPT), "--nodes", "2", "--seconds", "240"],
                            stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    # A reader thread, so a script that stalls before printing its address fails the test
    # at a deadline instead of blocking it forever (pytest here has no timeout plugin).
    out: queue.Queue = queue.Queue()
    reader = threading.Thread(target=_lines_to, args=(proc.stdout, out), daemon=True)
    reader.start()
    try:
        lines = []
        deadline = time.monotonic() + 180
        while not (lines and lines[-1].startswith("address: ")):
            try:
                line = out.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                pytest.fail(f"no address from local_cluster.py within 180 s: {''.join(lines)}"
                            f"{(tmp_path / 'cluster.err').read_text()}")
            if line is None:
                pytest.fail(f"local_cluster.py exited before printing its address (rc "
                            f"{proc.wait()}): {''.join(lines)}"
                            f"{(tmp_path / 'cluster.err').read_text()}")
            lines.append(line)
        address = lines[-1].split()[1]
        tmp = next(x for x in lines if "Ray temp folder " in x)
        tmp = tmp.rsplit("Ray temp folder ", 1)[1].rstrip(")\n")
        (tmp_path / "job.toml").write_text(
            'model = "oracle"\nhorizon = 1\nsave_piles = false\n'
            '[[sweep]]\npiles = [0]\nstrategies = ["greedy"]\n')
        r = subprocess.run([sys.executable, "-m", "wlplan.engine.cli", "run", "job.toml",
                            "--out", "out",
                            "--address", address, "--workers", "2", "--quiet"], cwd=tmp_path,
                           capture_output=True, text=True, env=env, timeout=180)
        assert r.returncode == 0, r.stderr
        assert "1 searches" in r.stdout
        workers = json.loads((tmp_path / "out" / "job.json").read_text())["workers"]
        assert len({w["node_id"] for w in workers}) == 2
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        rest = []
        while (line := out.get(timeout=30)) is not None:  # up to the end of its output
            rest.append(line)
        assert "cluster stopped" in "".join(rest)
        assert proc.returncode == 0
        assert not Path(tmp).exists()  # its private Ray temp folder is gone with it
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        err.close()


class TestThePoolFollowsTheCluster:
    def test_workers_the_cluster_lacks_are_waited_for_then_a_one_line_error(
            self, tmp_path, one_node, monkeypatch, capsys):
        import ray

        monkeypatch.setenv("WLPLAN_CLUSTER_WAIT_S", "1")
        (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
        ray.init(address=one_node.address, log_to_driver=False, logging_level="ERROR")
        want = int(ray.cluster_resources()["CPU"]) + 1
        code = main(["run", str(tmp_path / "job.toml"), "--out", str(tmp_path / "out"),
                     "--address", one_node.address, "--workers", str(want), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2
        assert err[0].startswith(f"wlplan: waiting for {want} CPU(s) on the Ray cluster")
        assert err[-1] == (f"wlplan run: error: waited 1 s for {want} CPU(s) on the Ray cluster "
                           f"at {one_node.address} (--workers {want}) and found {want - 1}: "
                           "lower --workers or add nodes (WLPLAN_CLUSTER_WAIT_S sets the wait)")
        assert not (tmp_path / "out").exists()

    def test_a_node_that_joins_mid_job_gets_work_and_the_plans_match(
            self, tmp_path, one_node, monkeypatch):
        import ray

        local = run_job(parse_job(JOB), tmp_path / "local", workers=0, model=MODEL,
                        progress=False)
        real_end_round = pool_mod.WorkerPool.end_round
        joined = []

        def end_round(pool):
            real_end_round(pool)
            if joined:
                return
            # After the job's first round is sent: a machine joins the running job.
            joined.append(_local_cluster().add_local_node(one_node, 1))
            # Hold the driver between rounds, as a long round would, until the pool has
            # let the new node's actor in by itself.
            before, deadline = len(pool), time.monotonic() + 120
            while len(pool) == before:
                assert time.monotonic() < deadline, "the new node's actor never joined"
                time.sleep(0.5)
                real_end_round(pool)

        monkeypatch.setattr(pool_mod.WorkerPool, "end_round", end_round)
        grown = run_job(parse_job(JOB), tmp_path / "cluster", address=one_node.address,
                        model=MODEL, progress=False)
        new_node = joined[0].node_id
        workers = json.loads((tmp_path / "cluster" / "job.json").read_text())["workers"]
        assert len(workers) == int(ray.cluster_resources()["CPU"])  # one actor per CPU
        on_new = [w for w in workers if w["node_id"] == new_node]
        assert len(on_new) == 1 and on_new[0]["calls"] > 0, workers
        assert set(grown) == set(local)
        for label, rec in local.items():
            assert_close(grown[label].to_json(), rec.to_json(), label)


def test_wait_for_cpus_prints_progress_and_returns_when_they_are_there():
    counts, lines, now = iter([0, 0, 1, 1, 3]), [], [0.0]

    def sleep(s):
        now[0] += s

    got = pool_mod.wait_for_cpus(2, lambda: next(counts), address="HEAD:6379", workers=2,
                                 timeout_s=60, say=lines.append, clock=lambda: now[0],
                                 sleep=sleep)
    assert got == 3  # every CPU there is reported, not only those asked for
    assert lines == [
        "wlplan: waiting for 2 CPU(s) on the Ray cluster at HEAD:6379 (--workers 2); 0 there "
        "now; giving up after 60 s (WLPLAN_CLUSTER_WAIT_S)",
        "wlplan: 1 of 2 CPU(s) on the Ray cluster after 2 s",
        "wlplan: 3 CPU(s) on the Ray cluster after 4 s"]


def test_wait_for_cpus_without_workers_waits_for_one_and_names_what_it_found():
    now = [0.0]

    def sleep(s):
        now[0] += s

    with pytest.raises(InputError) as exc:
        pool_mod.wait_for_cpus(1, lambda: 0, address="auto", workers=None, timeout_s=5,
                               say=lambda line: None, clock=lambda: now[0], sleep=sleep)
    assert str(exc.value) == ("waited 5 s for 1 CPU(s) on the Ray cluster at auto (at least "
                              "one, for one worker) and found 0: are the worker nodes up? "
                              "(WLPLAN_CLUSTER_WAIT_S sets the wait)")
    assert now[0] == 5  # gave up at the timeout, not before or long after


@pytest.mark.parametrize("text", ["", "ten", "0", "-5", "inf", "nan"])
def test_a_bad_cluster_wait_is_a_clear_error(monkeypatch, text):
    monkeypatch.setenv("WLPLAN_CLUSTER_WAIT_S", text)
    with pytest.raises(InputError, match="WLPLAN_CLUSTER_WAIT_S must be a number of seconds"):
        pool_mod._cluster_wait_s()


def _lines_to(stream, out: queue.Queue) -> None:
    """Every line of ``stream`` into ``out``, then None at its end."""
    for line in stream:
        out.put(line)
    out.put(None)


def _yaml(name):
    return yaml.safe_load((ROOT / "cluster" / name).read_text())


def test_ray_up_config_passes_rays_own_validation():
    # What `ray up` runs before it touches a machine (private API: may move with Ray).
    from ray.autoscaler._private.util import prepare_config, validate_config

    cfg = _yaml("ray-cluster.yaml")
    validate_config(prepare_config(copy.deepcopy(cfg)))
    starts = cfg["head_start_ray_commands"] + cfg["worker_start_ray_commands"]
    assert all("--num-cpus=" in c for c in starts if "ray start" in c)  # resources pinned
    assert all("RAY_USAGE_STATS_ENABLED=0" in c for c in starts if "ray start" in c)


def test_ray_up_paths_follow_the_ssh_user_and_the_submit_commands_match():
    """The checkout goes to ~/ of whatever ssh_user is, the nodes install it from there,
    and every `ray job submit` for the ray up cluster (config comments, both guides)
    names a job file inside it, quoted so that the head's shell expands the ~."""
    cfg = _yaml("ray-cluster.yaml")
    [(remote, local)] = cfg["file_mounts"].items()
    assert remote.startswith("~/") and local == "."
    installed = [c.split()[-1] for c in cfg["setup_commands"] if "pip install" in c]
    assert [p for p in installed if p[0] in "~/."] == [remote]  # what pip installs from a path
    for name in ("cluster/ray-cluster.yaml", "cluster/README.md", "docs/cluster.md"):
        text = (ROOT / name).read_text()
        assert "/home/" not in text, name
        submits = re.findall(r"^[#\s]*(wlplan run '~/.*)$", text, flags=re.MULTILINE)
        assert submits, f"{name} shows no job submission to the ray up cluster"
        for line in submits:
            args = build_parser().parse_args(shlex.split(line, comments=True)[1:])
            assert (args.command, args.address) == ("run", "auto"), line
            job = str(args.job)
            assert job.startswith(remote + "/") and (ROOT / job[len(remote) + 1:]).is_file()


def test_one_dockerfile_whose_ray_and_python_are_the_pinned_ones():
    """cluster/Dockerfile is the only image recipe in the docs and files (a copy would
    drift from it), and its base image carries the Ray that pyproject pins and the
    manifests declare."""
    recipes = []
    for folder, dirs, files in os.walk(ROOT):
        # not into outputs, build trees, venvs or hidden folders (.git): no docs there
        dirs[:] = [d for d in dirs if not d.startswith(".")
                   and d not in ("out", "data", "build", "dist", "venv")]
        for f in files:
            path = Path(folder) / f
            if path.suffix in ("", ".md", ".yaml") and "FROM rayproject/ray" in path.read_text(
                    errors="replace"):
                recipes.append(path.relative_to(ROOT).as_posix())
    assert recipes == ["cluster/Dockerfile"]
    [base] = re.findall(r"^FROM (\S+)", (ROOT / "cluster" / "Dockerfile").read_text(), re.M)
    pins = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    ray_pin = next(d for d in pins if d.startswith("ray==")).removeprefix("ray==")
    assert base == f"rayproject/ray:{ray_pin}-py311-cpu"
    assert _yaml("kuberay-rayjob.yaml")["spec"]["rayClusterSpec"]["rayVersion"] == ray_pin


def test_kuberay_manifests_agree_and_the_entrypoint_parses():
    cluster, job = _yaml("kuberay-raycluster.yaml"), _yaml("kuberay-rayjob.yaml")
    assert (cluster["apiVersion"], cluster["kind"]) == ("ray.io/v1", "RayCluster")
    assert (job["apiVersion"], job["kind"]) == ("ray.io/v1", "RayJob")
    assert job["spec"]["rayClusterSpec"] == cluster["spec"]  # one cluster, described twice
    spec = cluster["spec"]
    groups = [spec["headGroupSpec"], *spec["workerGroupSpecs"]]
    pods = [c for g in groups for c in g["template"]["spec"]["containers"]]
    assert len({c["image"] for c in pods}) == 1
    assert all({"name": "RAY_USAGE_STATS_ENABLED", "value": "0"} in c["env"] for c in pods)
    for g in groups:  # ray start flags: KubeRay takes strings only
        assert g["rayStartParams"]["num-cpus"].isdigit()
        assert all(isinstance(v, str) for v in g["rayStartParams"].values())
    pin = next(c for c in _yaml("ray-cluster.yaml")["setup_commands"] if "ray[default]" in c)
    assert f"ray[default]=={spec['rayVersion']}" in pin  # same Ray for ray up and KubeRay
    argv = shlex.split(job["spec"]["entrypoint"])
    assert argv[0] == "wlplan"
    args = build_parser().parse_args(argv[1:])
    assert (args.command, args.address) == ("run", "auto")
    load_job(ROOT / Path(args.job).relative_to("/app"))  # the image holds the checkout at /app
