"""V-turn look-up table: hash/rebuild/stale logic, interpolation, bad input, CLI, benchmark."""

import json
import math
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from models.errors import InputError
from models.scenario import RECEIVER_POSE
from models.vturn import DEFAULT_PARAMS, vturn_cost
from models.vturn_table import (
    DEFAULT_GRID,
    DEFAULT_PATH,
    StaleTableError,
    TableGrid,
    VTurnTable,
    build_table,
    table_hash,
)

ROOT = Path(__file__).resolve().parents[2]
TINY = TableGrid.regular(x=(0.0, 2.0, 2), y=(1.0, 3.0, 2), theta_deg=(80.0, 100.0, 2),
                         mass=(0.0, 6000.0, 2))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("vturn") / "table.zarr"
    table = VTurnTable.open_or_build(path, grid=TINY, workers=2, progress=False)
    return path, table


def test_tiny_table_reopens_without_rebuilding(tiny):
    path, table = tiny
    again = VTurnTable.open_or_build(path, grid=TINY, progress=False)
    assert again.attrs["built"] == table.attrs["built"]  # loaded, not rebuilt
    np.testing.assert_array_equal(again.t2, table.t2)
    assert again.param_hash == table_hash(DEFAULT_PARAMS, TINY, RECEIVER_POSE)


def test_parameter_change_makes_the_table_stale_and_rebuilds_it(tiny, tmp_path):
    path, _ = tiny
    changed = replace(DEFAULT_PARAMS, rolling_coeff=0.02)
    assert table_hash(changed, TINY, RECEIVER_POSE) != table_hash(DEFAULT_PARAMS, TINY,
                                                                  RECEIVER_POSE)
    with pytest.raises(StaleTableError, match="other parameters"):
        VTurnTable.open(path, grid=TINY, params=changed)
    with pytest.raises(StaleTableError):
        VTurnTable.open(path, grid=replace(TINY, mass=(0.0, 5000.0)))
    with pytest.raises(StaleTableError):
        VTurnTable.open(path, grid=TINY, dump_pose=(-12.0, -3.0, 0.0))
    # a rebuild goes to a fresh copy here so the module fixture stays valid
    copy = tmp_path / "t.zarr"
    VTurnTable.open_or_build(path, grid=TINY, progress=False).save(copy)
    rebuilt = VTurnTable.open_or_build(copy, grid=TINY, params=changed, workers=1,
                                       progress=False)
    assert rebuilt.param_hash == table_hash(changed, TINY, RECEIVER_POSE)
    assert VTurnTable.open(copy, grid=TINY, params=changed).param_hash == rebuilt.param_hash
    assert not list(tmp_path.glob(".t.zarr.*"))  # atomic write left no temp dirs


def test_damaged_store_is_refused(tiny, tmp_path):
    path, table = tiny
    bad = tmp_path / "bad.zarr"
    table.save(bad)
    import zarr

    zarr.open_group(str(bad), mode="r+")["t1"][0, 0, 0] = np.nan
    with pytest.raises(StaleTableError, match="damaged"):
        VTurnTable.open(bad, grid=TINY)


def test_lookup_hits_nodes_and_batches_like_single_calls(tiny):
    _, table = tiny
    poses = TINY.poses()
    out = table.lookup(poses, 6000.0)
    np.testing.assert_allclose(out.t1, table.t1.ravel())
    np.testing.assert_allclose(out.w2, table.w2[..., 1].ravel())
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(0, 2, 9), rng.uniform(1, 3, 9),
                         rng.uniform(math.radians(80), math.radians(100), 9)])
    m = rng.uniform(0, 6000, 9)
    batch = table.lookup(q, m)
    for i in range(9):
        one = table.lookup(q[i:i + 1], m[i])
        for k in range(4):
            assert one[k][0] == pytest.approx(batch[k][i], rel=1e-12)
    # V-turn-2 work is linear in load between the two mass nodes
    mid = table.lookup(poses, 3000.0).w2
    np.testing.assert_allclose(mid, table.w2.mean(-1).ravel())


def test_grid_node_equals_direct_model(tiny):
    _, table = tiny
    c = vturn_cost((2.0, 1.0, math.radians(80)), mass=6000.0)
    got = table.lookup([[2.0, 1.0, math.radians(80)]], 6000.0)
    np.testing.assert_allclose([got.t1[0], got.w1[0], got.t2[0], got.w2[0]],
                               [c.t1, c.w1, c.t2, c.w2], rtol=1e-12)


def test_heading_is_wrapped_before_the_range_check(tiny):
    _, table = tiny
    a = table.lookup([[1.0, 2.0, math.radians(90)]], 0.0)
    b = table.lookup([[1.0, 2.0, math.radians(90 + 360)]], 0.0)
    assert a.t1[0] == pytest.approx(b.t1[0])


@pytest.mark.parametrize("pose, mass, match", [
    ([2.5, 2.0, 1.5], 0.0, "x"),
    ([1.0, 0.5, 1.5], 0.0, "y"),
    ([1.0, 2.0, math.radians(120)], 0.0, "theta"),
    ([1.0, 2.0, float("nan")], 0.0, "finite"),
    ([1.0, 2.0, 1.5], -1.0, ">= 0"),
    ([1.0, 2.0, 1.5], float("nan"), "finite"),
    ([1.0, 2.0, 1.5], 6001.0, "load mass"),
])
def test_bad_lookup_input_is_refused(tiny, pose, mass, match):
    _, table = tiny
    with pytest.raises(InputError, match=match):
        table.lookup([pose], mass)


def test_bad_shape_is_refused(tiny):
    _, table = tiny
    with pytest.raises(InputError, match="shape"):
        table.lookup(np.zeros((3, 2)), 0.0)


def test_bad_grid_is_refused():
    with pytest.raises(InputError):
        TableGrid.regular(x=(1.0, 0.0, 3))
    with pytest.raises(InputError):
        TableGrid.regular(mass=(100.0, 200.0, 2))


# --- the shipped table -----------------------------------------------------------------


def test_shipped_table_is_current_and_small():
    table = VTurnTable.open(DEFAULT_PATH)  # raises if stale for the code's parameters
    assert table.grid == DEFAULT_GRID
    size = sum(f.stat().st_size for f in DEFAULT_PATH.rglob("*") if f.is_file())
    assert size < 2_000_000


def _direct(task):
    pose, mass = task
    c = vturn_cost(pose, mass=mass)
    return c.t1, c.w1, c.t2, c.w2


def test_shipped_table_matches_direct_model_on_random_poses():
    """30 random off-grid poses (the 200-pose figure is in benchmarks/ and docs/vturn.md).

    The median must be within 1 %. A few poses sit where two V-turn shapes
    tie for the optimum and the optimal time jumps (docs/vturn.md, "Accuracy");
    multilinear interpolation cannot follow a jump, so the tail is bounded
    loosely here instead of by the 3 % goal.
    """
    table = VTurnTable.open(DEFAULT_PATH)
    rng = np.random.default_rng(123)
    g = DEFAULT_GRID
    n = 30
    poses = np.column_stack([rng.uniform(g.x[0], g.x[-1], n), rng.uniform(g.y[0], g.y[-1], n),
                             rng.uniform(g.theta[0], g.theta[-1], n)])
    mass = rng.uniform(0, g.mass[-1], n)
    with ProcessPoolExecutor(2) as ex:
        direct = np.array(list(ex.map(_direct, list(zip(poses, mass, strict=True)))))
    rel = np.abs(np.column_stack(table.lookup(poses, mass)) - direct) / direct
    assert (np.median(rel, axis=0) <= 0.01).all(), np.median(rel, axis=0)
    assert ((rel > 0.03).mean(axis=0) <= 0.2).all(), rel.max(axis=0)
    assert (rel[:, [1, 3]] <= 0.03).all()  # work: within 3 % everywhere


# --- entry points, run as users run them ------------------------------------------------------


def _wlplan(*args):
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "engine.cli", "vturn", *args], cwd=ROOT,
                          capture_output=True, text=True, env=env, timeout=120)


def test_cli_text_json_and_plot(tmp_path):
    r = _wlplan("--dig", "1", "2", "85", "--mass", "4.3")
    assert r.returncode == 0, r.stderr
    assert "V1 time [s]" in r.stdout and "direct" in r.stdout and "table" in r.stdout
    png = tmp_path / "v.png"
    r = _wlplan("--dig", "1", "2", "85", "--json", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["direct"]) == {"t1_s", "w1_MJ", "t2_s", "w2_MJ"}
    assert out["table"]["t1_s"] == pytest.approx(out["direct"]["t1_s"], rel=0.1)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args", [("--dig", "30", "2", "90"), ("--dig", "1", "2", "nan"),
                                  ("--dig", "1", "2", "90", "--mass", "-1")])
def test_cli_bad_input_is_one_line_exit_2(args):
    r = _wlplan(*args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("wlplan vturn: error:")


def test_benchmark_runs_quick():
    r = subprocess.run([sys.executable, "benchmarks/bench_vturn.py", "--quick"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "lookup, batch" in r.stdout and "table vs direct" in r.stdout


def test_build_table_parallel_equals_serial():
    grid = TableGrid.regular(x=(0.0, 1.0, 2), y=(2.0, 2.0 + 1e-3, 2), theta_deg=(90, 95, 2),
                             mass=(0.0, 1000.0, 2))
    a = build_table(grid=grid, workers=1, progress=False)
    b = build_table(grid=grid, workers=2, progress=False)
    np.testing.assert_array_equal(a.t2, b.t2)
