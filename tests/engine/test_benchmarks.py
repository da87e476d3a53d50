"""Every benchmark script runs once with a tiny budget, as users run it (a subprocess)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def bench(name, *args):
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *args],
                          capture_output=True, text=True, timeout=600, env=env)


def test_search_benchmark():
    r = bench("bench_search.py", "--model", "oracle", "--depths", "1", "2")
    assert r.returncode == 0, r.stderr
    rows = [line.split() for line in r.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert [row[0] for row in rows] == ["1", "2"]
    assert all(row[-1] == "True" for row in rows)  # serial and batched chose alike


@pytest.mark.slow
def test_engine_benchmark():
    r = bench("bench_engine.py", "--quick", "--model", "oracle", "--repeat", "2")
    assert r.returncode == 0, r.stderr
    assert "serial evaluator" in r.stdout and "peak memory" in r.stdout
    assert "each run's pair" in r.stdout and "the coordinator" in r.stdout
    assert "with both busy, 2 cores give at most" in r.stdout
    # the script compares the engine's plans with the serial plan and exits 1 if they differ
    assert "check: every engine plan equals the serial plan" in r.stdout


@pytest.mark.slow
def test_driver_benchmark_splits_the_cpu_and_replays():
    r = bench("bench_driver.py", "--quick")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("machine: ")
    (line,) = [x for x in r.stdout.splitlines() if x.strip().startswith("this code:")]
    assert "driver" in line and "workers" in line and "replay" in line
    assert "check: the replays computed no prediction: True" in r.stdout


def test_driver_benchmark_runs_a_job_file_on_the_piles_given(tmp_path):
    """``--job``: the job file's sweeps, each on ``--piles``; a file it cannot read is a
    one-line error."""
    job = tmp_path / "job.toml"
    job.write_text('model = "neural"\nhorizon = 2\n[[sweep]]\npiles = [5]\n'
                   'strategies = ["greedy"]\nclosed_loop = [false, true]\nsave_piles = true\n')
    r = bench("bench_driver.py", "--job", str(job), "--piles", "0", "--workers", "0")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{job}, every sweep on piles [0], 0 worker(s)" in r.stdout
    assert "check: the replays computed no prediction: True" in r.stdout
    r = bench("bench_driver.py", "--job", str(tmp_path / "missing.toml"))
    assert r.returncode != 0 and "cannot read the job file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    job.write_text('horizon = 2\n[[sweep]]\nstrategies = ["sideways"]\n')
    r = bench("bench_driver.py", "--job", str(job), "--piles", "0", "--workers", "0")
    assert r.returncode != 0 and "sideways" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_demo_benchmark_prints_the_split():
    """bench_demo runs `wlplan demo` as users do and splits its end to end with the run's
    job.json (phases): the parts it names are there and its check passes."""
    r = bench("bench_demo.py", "--quick", "--model", "oracle", "--workers", "0")
    assert r.returncode == 0, r.stdout + r.stderr
    for part in ("Python start-up and imports", "piles, world model, V-turn table", "job graph",
                 "execution (simulator)", "plots", "writes", "Ray's shutdown, the table, exit"):
        assert part in r.stdout
    assert r.stdout.startswith("machine: ")
    assert "check: all 4 searches finished with results.json and plots" in r.stdout
    floor = next(line for line in r.stdout.splitlines() if line.startswith("planning's own"))
    for part in ("start", "imports", "pile", "world model", "V-turn table", "nothing after it"):
        assert part in floor


def test_action_headroom_example(tmp_path):
    """The ceiling script of docs/world-model.md runs and reports shares in [0, 1]."""
    import json

    out = tmp_path / "headroom.json"
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "action_headroom.py"),
                        "--poses", "2", "--samples", "3", "--workers", "1", "--json", str(out)],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    got = json.loads(out.read_text())
    assert got["poses"] == 2 and got["samples"] == 3
    assert len(got["results"]) == 15  # 3 radii × (3 linear steps, quadratic, best sample)
    for v in got["results"].values():
        assert v["beats_initial"] in (0.0, 0.5, 1.0)  # a share of two poses
    assert "best sample R=0.05" in r.stdout  # the table printed


def test_action_headroom_executes_what_it_reports():
    """Per pose: the initial guess's cost is the simulator's, and a seed gives one answer."""
    import importlib.util

    import numpy as np
    from wlplan.engine.commands.eval_model import _fresh
    from wlplan.models.scenario import load_cost
    from wlplan.models.simulator import A_LOAD_INITIAL, simulate

    spec = importlib.util.spec_from_file_location("headroom", ROOT / "examples" /
                                                  "action_headroom.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _, states = _fresh(1, 0, 10)
    hf, pose = states[0]
    first = mod._pose((0, hf, pose, 3, 0))
    assert first == mod._pose((0, hf, pose, 3, 0))
    r = simulate(hf, pose, np.asarray(A_LOAD_INITIAL))
    assert first["initial"] == float(load_cost(r.mass, r.time, r.work))
    assert all(np.isfinite(v) for v in first.values())


def _example(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_vturn_ceiling_example(tmp_path):
    """The V-turn ceiling script of docs/vturn.md runs and reports every search × look-up."""
    import json

    out = tmp_path / "ceiling.json"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "vturn_ceiling.py"), "--quick",
                        "--workers", "1", "--json", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    got = json.loads(out.read_text())
    assert got["poses"] == 6 and got["grid_nodes"] == 18
    for rules in got["searches"].values():
        for s in rules.values():
            assert len(s["median_pct"]) == len(s["max_pct"]) == 4
            assert 0 <= s["poses_over"] <= 6 and 0.0 <= s["p_clean_200"] <= 1.0
    assert got["shipped_search_gap"]["vturns"] == 12
    assert "shipped search vs thorough" in r.stdout


def test_vturn_ceiling_shipped_search_is_the_direct_model():
    """Its "shipped" search and leg integration give the direct model's numbers bit for bit,
    so the ceiling it reports is against the model the table is built from."""
    import numpy as np
    from wlplan.models.vturn import vturn_cost, vturn_paths_branches

    mod = _example("vturn_ceiling")
    pose = np.array([-3.0, 2.0, np.radians(70.0)])
    got = mod.branches(pose, "shipped")
    b1, b2 = vturn_paths_branches(pose)
    assert np.array_equal(got[0, :, 0], [b.objective for b in b1])
    assert np.array_equal(got[1, :, 0], [b.objective for b in b2])
    direct = vturn_cost(pose, mass=3000.0)
    tw = []
    for v, (start, end, mags) in enumerate(mod._legs_of(pose)):
        k = int(np.argmin(got[v, :, 0]))
        # the switch-back comes back through the box map's sines: equal to rounding
        assert mod.objective_at(start, end, mags, got[v, k, 1:]) == pytest.approx(got[v, k, 0],
                                                                                  rel=1e-9)
        tw += mod.time_work(start, end, mags, got[v, k, 1:], 3000.0 if v else 0.0, v == 0)
    assert tw == [direct.t1, direct.w1, direct.t2, direct.w2]
    # the thorough search never ends above the shipped one's optimum here
    assert (mod.branches(pose, "thorough")[:, :, 0].min(1) <= got[:, :, 0].min(1)).all()


def test_psi_reach_example_groups_every_loading_once(tmp_path):
    """docs/world-model.md's reach table: on one pile, 5 fresh and 45 dug loadings, each in
    exactly one reach group, with the executed M and ψ's error of the loadings in it."""
    import json

    import numpy as np

    mod = _example("psi_reach")
    rows = np.array([(0, 3.5, 4000.0, 4100.0), (2, 2.0, 2000.0, 3000.0),
                     (3, 6.0, 1000.0, 1500.0), (4, 3.5, 4000.0, 3900.0)])
    got = mod.table(rows)
    assert got["fresh"]["n"] == 1 and got["dug"]["n"] == 3
    dug = got["dug"]["groups"]
    assert abs(dug["all"]["psi_m"] - (1000 + 500 + 100) / 3 / (7000 / 3)) < 1e-12
    assert abs(sum(g["share"] for k, g in dug.items() if k != "all") - 1.0) < 1e-12
    assert dug[mod.BIN_NAMES[0]]["psi_m"] == 0.5 and dug[mod.BIN_NAMES[3]]["m_mean"] == 1000.0
    out = tmp_path / "reach.json"
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "psi_reach.py"), "--piles", "1",
                        "--json", str(out)], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    got = json.loads(out.read_text())
    assert got["fresh"]["n"] == 5 and got["dug"]["n"] == 45
    assert abs(sum(g["share"] for k, g in got["dug"]["groups"].items() if k != "all") - 1) < 1e-9
    assert 0 < got["dug"]["groups"]["all"]["psi_m"] < 1


def test_psi_ceiling_reach_sees_the_datasets_loadings_through_another_window(tmp_path):
    """psi_ceiling --reach: the long window's and the strip's samples are the dataset's own
    loadings (the same piles, steps, actions and outcomes, so one split), and the three
    rows are printed."""
    import json

    import numpy as np
    from wlplan.models.dataset import load

    out = tmp_path / "ceiling.json"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "psi_ceiling.py"), "--reach",
                        "--samples", "150", "--epochs", "1", "--out", str(tmp_path),
                        "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    reach, base = np.load(tmp_path / "reach-150.npz"), load(tmp_path / "shipped-150.zarr")
    assert reach["h_reach"].shape == (150, 48, 48) and reach["h_strip"].shape == (150, 105, 32)
    for k in ("a_load", "mtw", "pile", "step"):
        assert np.array_equal(reach[k], base[k]), k
    runs = json.loads(out.read_text())
    nudges = runs.pop("nudges")
    assert len(runs) == 3 and all(run["train_samples"] > 0 and "on_training_piles" in run
                                  for run in runs.values())
    assert set(nudges) == {"fresh", "dug"} and reach["nudge"].shape == (30, 4, 3)
    assert all(len(v) == 3 and min(v) >= 0 for face in nudges.values() for v in face.values())
    assert "3.0 m back to 6.6 m ahead" in r.stdout and "the simulator's strip" in r.stdout


def test_psi_ceiling_training_fits_psi_as_wlplan_train_does(tmp_path):
    """psi_ceiling --training: each row is wlplan train's ψ fit (the first row's settings
    give the very ψ training.train fits on the same data, seed and patience), with one
    setting changed."""
    import json

    import torch
    from wlplan.models import training

    out = tmp_path / "training.json"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "psi_ceiling.py"), "--training",
                        "--samples", "150", "--out", str(tmp_path), "--json", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    runs = json.loads(out.read_text())
    assert len(runs) == 6 and "AdamW, weight decay 0.1" in r.stdout
    for run in runs.values():
        assert set(run) >= {"val", "test", "train", "epochs"} and run["epochs"] >= 1
        assert all(0 <= run[s]["all"][q] < 10 for s in ("val", "test", "train") for q in "MTW")
    # the first row is wlplan train's own ψ at patience 4: the same best validation loss
    torch.set_num_threads(1)
    report = training.train(training.TrainConfig(
        data=str(tmp_path / "shipped-150.zarr"), out=str(tmp_path / "w"), threads=1,
        epochs_phi=1, patience=4), log=lambda line: None)
    shipped = next(iter(runs.values()))
    assert abs(shipped["best_val_loss"] - report["fit"]["psi"]["best_val_loss"]) < 1e-6


def test_psi_ceiling_placement_cuts_psi_windows_at_the_dataset_poses(tmp_path):
    """psi_ceiling --placement: the windows cut 0.6 m behind the dig point are the stored ψ
    windows, row for row, so its fit is the shipped one's; the other placements differ,
    and every placement is printed."""
    import importlib.util
    import json

    import numpy as np
    from wlplan.models.dataset import load

    out = tmp_path / "placement.json"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "psi_ceiling.py"),
                        "--placement", "--samples", "150", "--out", str(tmp_path),
                        "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    spec = importlib.util.spec_from_file_location("psi_ceiling",
                                                  ROOT / "examples" / "psi_ceiling.py")
    ceiling = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ceiling)
    d = load(tmp_path / "shipped-150.zarr")
    placed = {back: np.load(tmp_path / "placed-150" / f"{back:+.1f}.npy")
              for back in ceiling.PLACEMENTS}
    assert np.array_equal(placed[0.6], d["h_psi"])
    assert all(v.shape == d["h_psi"].shape for v in placed.values())
    assert not np.allclose(placed[0.2], d["h_psi"])
    runs = json.loads(out.read_text())
    assert len(runs) == len(ceiling.PLACEMENTS) and sum("(shipped)" in k for k in runs) == 1
    shipped = next(v for k, v in runs.items() if "(shipped)" in k)
    own = ceiling.fit_as_trained(tmp_path / "shipped-150.zarr", {})
    assert abs(shipped["best_val_loss"] - own["best_val_loss"]) < 1e-6
    assert len({v["best_val_loss"] for v in runs.values()}) == len(runs)
    assert "0.8 m ahead of the dig point to 4.4 m ahead" in r.stdout


def test_phi_window_measures_the_balance_against_where_the_soil_leaves(tmp_path):
    """phi_window: the map loses M / ρ (the simulator conserves soil), a window long enough
    for every cut holds nearly all of a loading's height change and the balance with an
    exact ψ is near exact there, and every window's row is printed."""
    import json

    out = tmp_path / "phi_window.json"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "phi_window.py"), "--piles", "1",
                        "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    got = json.loads(out.read_text())
    assert got["conservation_max_m3"] < 1e-5
    assert got["fresh"]["n"] == 5 and got["dug"]["n"] == 45
    long = next(k for k in got["dug"] if k.startswith("10.4 m"))
    shipped = next(k for k in got["dug"] if k.endswith("(shipped)"))
    for face in ("fresh", "dug"):
        assert got[face][long]["balance_error"] < 0.02
        assert got[face][long]["change_outside"] < 0.02
        assert 0 <= got[face][shipped]["change_outside"] <= 1
    assert r.stdout.count("\n| ") == 8  # the header, its rule and six windows


def test_phi_window_train_moves_only_the_phi_window(tmp_path):
    """phi_window --train: each placement's dataset holds the same loadings (so the same ψ
    windows and outcomes) with Φ's windows cut at its own placement, and both are printed."""
    import json

    import numpy as np
    import zarr
    from wlplan.models.dataset import load
    from wlplan.models.errors import InputError

    out = tmp_path / "train.json"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "phi_window.py"), "--train",
                        "--samples", "150", "--epochs", "1", "--out", str(tmp_path),
                        "--json", str(out)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    shipped = load(tmp_path / "back-0.0-150-1" / "data.zarr")
    with pytest.raises(InputError, match="holds windows"):  # cut at another Φ window
        load(tmp_path / "back-0.8-150-1" / "data.zarr")
    g = zarr.open_group(str(tmp_path / "back-0.8-150-1" / "data.zarr"), mode="r")
    back = {k: np.asarray(g[k][...]) for k in shipped}
    for k in ("h_psi", "a_load", "mtw", "pile", "step"):
        assert np.array_equal(shipped[k], back[k]), k
    # 0.8 m back is 8 rows: the shipped window's first rows are the other one's 9th on
    assert np.abs(shipped["h_phi"][:, :44] - back["h_phi"][:, 8:]).max() < 1e-5
    assert not np.allclose(shipped["h_phi"], back["h_phi"])
    runs = json.loads(out.read_text())
    assert [run["back"] for run in runs] == [0.0, 0.8] and runs[0]["psi_M"] == runs[1]["psi_M"]
    assert all(len(run["rollout"]) == 8 for run in runs)
    assert "0.0 m behind to 5.2 m ahead (shipped)" in r.stdout
    assert "0.8 m behind to 4.4 m ahead |" in r.stdout
