"""V-turn look-up table: hash/rebuild/stale logic, interpolation, bad input, CLI, benchmark."""

import dataclasses
import json
import math
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from wlplan.models.errors import InputError
from wlplan.models.scenario import RECEIVER_POSE
from wlplan.models.vturn import DEFAULT_PARAMS, vturn_cost
from wlplan.models.vturn_table import (
    DEFAULT_GRID,
    DEFAULT_PATH,
    StaleTableError,
    TableGrid,
    VTurnTable,
    build_table,
    table_hash,
)

from tests.cli import wlplan, wlplan_process

ROOT = Path(__file__).resolve().parents[2]
TINY = TableGrid.regular(x=(0.0, 2.0, 2), y=(1.0, 3.0, 2), theta_deg=(80.0, 100.0, 2),
                         mass=(0.0, 6000.0, 2))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("vturn") / "table.zarr"
    table = VTurnTable.open_or_build(path, grid=TINY, workers=2, progress=False)
    return path, table


def test_tiny_table_reopens_without_rebuilding(tiny, monkeypatch):
    import wlplan.models.vturn_table as vt

    path, table = tiny

    def no_build(*args, **kwargs):
        raise AssertionError("a current table was rebuilt")

    monkeypatch.setattr(vt, "build_table", no_build)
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
    # at a node the look-up is the node's best branch, its legs read off the leg tables
    np.testing.assert_allclose(out.t1, table.t1.ravel(), rtol=2e-3)
    np.testing.assert_allclose(out.w2, table.w2[..., 1].ravel(), rtol=2e-3)
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(0, 2, 9), rng.uniform(1, 3, 9),
                         rng.uniform(math.radians(80), math.radians(100), 9)])
    m = rng.uniform(0, 6000, 9)
    batch = table.lookup(q, m)
    for i in range(9):
        one = table.lookup(q[i:i + 1], m[i])
        for k in range(4):
            assert one[k][0] == pytest.approx(batch[k][i], rel=1e-12)
    # V-turn-2 is linear in load between the two mass nodes; V-turn-1 runs empty
    lo, mid, hi = (table.lookup(poses, m) for m in (0.0, 3000.0, 6000.0))
    np.testing.assert_allclose(mid.w2, 0.5 * (lo.w2 + hi.w2), rtol=1e-12)
    np.testing.assert_allclose(mid.t2, 0.5 * (lo.t2 + hi.t2), rtol=1e-12)
    np.testing.assert_array_equal(mid.t1, hi.t1)


def test_grid_node_equals_direct_model(tiny):
    _, table = tiny
    c = vturn_cost((2.0, 1.0, math.radians(80)), mass=6000.0)
    np.testing.assert_array_equal([table.t1[1, 0, 0], table.w2[1, 0, 0, 1]], [c.t1, c.w2])
    got = table.lookup([[2.0, 1.0, math.radians(80)]], 6000.0)
    # the leg tables are linear over 1 cm of leg; the direct model's time has 10 ms steps
    np.testing.assert_allclose([got.t1[0], got.w1[0], got.t2[0], got.w2[0]],
                               [c.t1, c.w1, c.t2, c.w2], rtol=2e-3)


def test_table_follows_a_switch_of_branch_between_two_nodes():
    """Regression: interpolating the optimal time across a branch switch was off by ~5 %.

    At (-4.95, 2.05) the best V-turn-1 changes shape near 62.5°: time drops by
    1.4 s. Nodes at 60° and 65°; the table follows each branch on its own side.
    Close to the switch it can still pick the wrong one (docs/vturn.md).
    """
    grid = TableGrid.regular(x=(-5.0, -4.9, 2), y=(2.0, 2.1, 2), theta_deg=(60.0, 65.0, 2),
                             mass=(0.0, 1000.0, 2))
    table = build_table(grid=grid, workers=1, progress=False)
    for deg in (61.0, 64.0):
        pose = (-4.95, 2.05, math.radians(deg))
        assert table.lookup([pose], 0.0).t1[0] == pytest.approx(vturn_cost(pose).t1, rel=0.015)
    # the node optima, interpolated across the switch, miss by more than twice as much
    mid = vturn_cost((-4.95, 2.05, math.radians(61.0))).t1
    blend = 0.8 * table.t1[..., 0].mean() + 0.2 * table.t1[..., 1].mean()
    assert abs(blend / mid - 1) > 0.02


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


def test_shipped_table_at_its_nodes_is_the_direct_model():
    """Regression: at some nodes the look-up took another branch (28 % off in time).

    Wrapping the heading moved it 2e-16 below the node, into the cell below,
    where a branch missing at corners of ~1e-16 weight was refused. Every node is
    checked against the node optima the table stores, and those, at a few nodes,
    against the direct model recomputed here (it costs ~10-100 ms a pose).
    """
    table = VTurnTable.open(DEFAULT_PATH)
    poses = DEFAULT_GRID.poses()
    for k, m in enumerate(DEFAULT_GRID.mass):
        got = table.lookup(poses, m)
        want = (table.t1, table.w1, table.t2[..., k], table.w2[..., k])
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w.ravel(), rtol=2e-3)
    rng = np.random.default_rng(5)
    for i in rng.choice(len(poses), size=6, replace=False):
        k = int(rng.integers(len(DEFAULT_GRID.mass)))
        m = DEFAULT_GRID.mass[k]
        c = vturn_cost(poses[i], mass=m)
        direct = [c.t1, c.w1, c.t2, c.w2]
        ijk = np.unravel_index(i, DEFAULT_GRID.shape[:3])  # poses() runs in C order
        stored = [table.t1[ijk], table.w1[ijk], table.t2[(*ijk, k)], table.w2[(*ijk, k)]]
        # built on another machine, maybe: Powell stops at ftol = 1e-9 on the objective,
        # so rounding can move each component of the optimum by more than that
        np.testing.assert_allclose(stored, direct, rtol=1e-6, err_msg=f"node {i}")
        got = table.lookup(poses[i:i + 1], m)
        # the leg tables are linear over 1 cm of leg; the direct model's time has 10 ms steps
        np.testing.assert_allclose([v[0] for v in got], direct, rtol=2e-3, err_msg=f"node {i}")


def _direct(task):
    pose, mass = task
    c = vturn_cost(pose, mass=mass)
    return c.t1, c.w1, c.t2, c.w2


def test_shipped_table_matches_direct_model_on_random_poses():
    """Table vs direct model on 200 random off-grid poses (issue: median <= 1 %, max <= 3 %).

    The median goal holds; the max goal does not (docs/vturn.md, "Accuracy"):
    where two branches of the V-turn nearly tie, or a branch's objective bends
    sharply inside a cell, the table can pick the other branch and miss by the
    jump in time (5-30 %). That happens at ~4 % of poses, mostly within ~7 m of
    the receiver (x < 0 m), against ~9 % for the single-branch table this one
    replaced. The bounds below hold the measured shares with some margin.
    """
    table = VTurnTable.open(DEFAULT_PATH)
    rng = np.random.default_rng(123)
    g = DEFAULT_GRID
    n = 200
    poses = np.column_stack([rng.uniform(g.x[0], g.x[-1], n), rng.uniform(g.y[0], g.y[-1], n),
                             rng.uniform(g.theta[0], g.theta[-1], n)])
    mass = rng.uniform(0, g.mass[-1], n)
    with ProcessPoolExecutor(2) as ex:
        direct = np.array(list(ex.map(_direct, list(zip(poses, mass, strict=True)),
                                      chunksize=8)))
    rel = np.abs(np.column_stack(table.lookup(poses, mass)) - direct) / direct  # t1 w1 t2 w2
    assert (np.median(rel, axis=0) <= 0.01).all(), np.median(rel, axis=0)
    miss = (rel > 0.03).any(axis=1)
    assert miss.mean() <= 0.08, rel.max(axis=0)
    assert miss[poses[:, 0] >= 0.0].mean() <= 0.03, rel[poses[:, 0] >= 0.0].max(axis=0)


# --- entry points, run as users run them ------------------------------------------------------


def test_cli_text_json_and_plot(tmp_path):
    """The text table in a process of its own (the command's smoke test), JSON and plot
    in this one."""
    r = wlplan_process("vturn", "--dig", "1", "2", "85", "--mass", "4.3", cwd=ROOT,
                       MPLBACKEND="Agg", timeout=120)
    assert r.returncode == 0, r.stderr
    assert "V1 time [s]" in r.stdout and "direct" in r.stdout and "table" in r.stdout
    png = tmp_path / "v.png"
    r = wlplan("vturn", "--dig", "1", "2", "85", "--json", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["direct"]) == {"t1_s", "w1_MJ", "t2_s", "w2_MJ"}
    assert out["table"]["t1_s"] == pytest.approx(out["direct"]["t1_s"], rel=0.1)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args", [("--dig", "30", "2", "90"), ("--dig", "1", "2", "nan"),
                                  ("--dig", "1", "2", "90", "--mass", "-1")])
def test_cli_bad_input_is_one_line_exit_2(args):
    r = wlplan("vturn", *args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("wlplan vturn: error:")


def test_benchmark_runs_quick():
    r = subprocess.run([sys.executable, "benchmarks/bench_vturn.py", "--quick"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "lookup, batch" in r.stdout and "table vs direct" in r.stdout
    (check,) = [line for line in r.stdout.splitlines() if line.startswith("check: ")]
    # the script's own verdicts: the direct model recomputed at the tiny grid's 8 nodes
    # × 2 mass nodes, and the table's stored node optima at every node
    assert "at 16 (node, mass node) pairs equals the direct model vturn_cost" in check
    verdicts = [part.rsplit(": ", 1)[1] for part in check.split("; ")]
    assert verdicts == ["True", "True", "not checked (--quick grid)"], check


def test_build_table_parallel_equals_serial():
    grid = TableGrid.regular(x=(0.0, 1.0, 2), y=(2.0, 2.0 + 1e-3, 2), theta_deg=(90, 95, 2),
                             mass=(0.0, 1000.0, 2))
    a = build_table(grid=grid, workers=1, progress=False)
    b = build_table(grid=grid, workers=2, progress=False)
    fields = [f.name for f in dataclasses.fields(VTurnTable)
              if isinstance(getattr(a, f.name), np.ndarray)]
    # every array the table stores, so a field added later is compared too
    assert {"t1", "w1", "t2", "w2", "switch", "lengths", "branch_objective", "branch_legs",
            "leg_time", "leg_work"} <= set(fields)
    for name in fields:
        # NaN marks a pruned branch (branch_objective): equal where both are NaN
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.grid == b.grid and a.param_hash == b.param_hash
