import json

import numpy as np
import pytest
import zarr

from tests.cli import wlplan, wlplan_process


@pytest.mark.parametrize("closed", [False, True])
def test_plan_writes_results_heightfields_and_plots(tmp_path, closed):
    """Open loop in a process of its own (the command's smoke test), closed in this one."""
    out = tmp_path / "run"
    args = ["plan", "--model", "oracle", "--strategy", "greedy", "--cycles", "2", "--out",
            str(out), "--json"] + (["--closed-loop"] if closed else [])
    r = wlplan(*args) if closed else wlplan_process(*args, timeout=600)
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout)
    assert rec == json.loads((out / "results.json").read_text())
    assert len(rec["cycles"]) == 2 and rec["closed_loop"] is closed
    assert rec["evaluator"] == "batched"  # the default; serial differs in the last bits
    c = rec["cycles"][0]
    assert set(c["predicted"]) == {"load", "vturn1", "vturn2", "dump"}
    # With the simulator as the world model, prediction and execution agree.
    assert c["predicted"]["load"]["M_kg"] == pytest.approx(c["executed"]["load"]["M_kg"])
    assert rec["predictions"]["requested"] >= rec["predictions"]["computed"] > 0
    piles = zarr.open_group(str(out / "piles.zarr"), mode="r")
    assert piles["executed"].shape == (3, 180, 320)
    assert not np.array_equal(piles["executed"][0], piles["executed"][2])
    for png in ("pile_after_5.png", "cycles.png", "dig_sequence.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--strategy", "tree", "--depth", "20", "--cycles", "15"], "exceeds the horizon"),
        (["--strategy", "tree", "--depth", "0"], "positive"),
        (["--strategy", "best"], "unknown strategy"),
        (["--receiver", "0", "5", "0"], "inside the pile"),
        (["--region", "3", "3", "0", "6"], "empty"),
        (["--pile", "nope.npy"], "not found"),
    ],
)
def test_bad_plan_input_writes_nothing(tmp_path, args, message):
    out = tmp_path / "run"
    r = wlplan("plan", "--model", "oracle", "--out", str(out), *args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_nan_pile_is_refused(tmp_path):
    z = np.zeros((180, 320), np.float32)
    z[10, 10] = np.nan
    np.save(tmp_path / "nan.npy", z)
    r = wlplan("plan", "--model", "oracle", "--pile", str(tmp_path / "nan.npy"), "--out",
               str(tmp_path / "run"))
    assert r.returncode == 2 and "non-finite" in r.stderr
    assert not (tmp_path / "run").exists()
