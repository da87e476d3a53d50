"""The engine on a two-node Ray cluster (loopback): work reaches both nodes, results match.

The cluster is ``cluster/local_cluster.py``: two raylets of one CPU each on
127.0.0.1, so each of two actors must land on its own node. The cluster files
for real machines (``ray up``, KubeRay) are checked for consistency here too.
"""

import copy
import importlib.util
import json
import os
import queue
import secrets
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from wlplan.engine.cli import build_parser
from wlplan.engine.job import load_job, parse_job
from wlplan.engine.runner import run_job
from wlplan.models.world_model import OracleWorldModel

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


@pytest.fixture
def cluster(tmp_path, monkeypatch):
    import ray

    ray.shutdown()  # an embedded Ray left by another module would be joined instead
    # set before the cluster starts; the cluster's shutdown drops Ray's cached token while
    # it is still set, so the next Ray in this process reads the usual sources again
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(_token_file(tmp_path)))
    lc = _local_cluster()
    with lc.private_ray_tmpdir():
        c = lc.start_local_cluster(nodes=2, cpus_per_node=1)
        try:
            yield c
        finally:
            ray.shutdown()  # nothing Ray-initialised is left for the next module
            c.shutdown()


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
