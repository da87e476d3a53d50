"""Planning from a pile inside a plan's own piles.zarr ([N+1, ny, nx]): --array and --index."""

import json

import numpy as np
import pytest
from wlplan.engine.job import parse_job
from wlplan.engine.piles import PileSource
from wlplan.engine.records import ScenarioRecord
from wlplan.engine.results import write_heightfields
from wlplan.engine.settings import SearchSettings
from wlplan.models.errors import InputError
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.simulator import simulate

from tests.cli import wlplan


@pytest.fixture(scope="module")
def piles(tmp_path_factory):
    """A piles.zarr as plan writes it: the initial pile, then after each of 2 loadings."""
    hf = reference_pile(0)
    states = [hf]
    for _ in range(2):
        states.append(simulate(states[-1], listup(states[-1])[0], (1.0, 0.0, 0.5, 0.5))
                      .heightfield)
    path = tmp_path_factory.mktemp("plan") / "piles.zarr"
    write_heightfields(path, {"predicted": states, "executed": states[::-1]}, hf.origin, hf.cell)
    return path, [s.z.astype(np.float32) for s in states]


def test_index_picks_one_pile_of_the_array(piles):
    path, z = piles
    for k in (0, 1, 2):
        hf = PileSource(seed=None, path=str(path), array="predicted", index=k).load()
        assert np.array_equal(hf.z, z[k])
    last = PileSource(seed=None, path=str(path), array="predicted", index=-1).load()
    assert np.array_equal(last.z, z[2])
    assert np.array_equal(
        PileSource(seed=None, path=str(path), array="executed", index=0).load().z, z[2])
    assert PileSource(seed=None, path=str(path), array="executed", index=1).label() \
        == "piles-executed-1"


@pytest.mark.parametrize("array, index, message", [
    ("executed", None, "holds 3 piles"),
    ("executed", 3, "index 3 is not one of them"),
    ("executed", -4, "index -4 is not one of them"),
    (None, 1, "is a Zarr group"),
])
def test_bad_index_is_a_clear_error(piles, array, index, message):
    path, _ = piles
    with pytest.raises(InputError, match=message):
        PileSource(seed=None, path=str(path), array=array, index=index).load()


def test_index_on_a_single_pile_is_refused(tmp_path):
    np.save(tmp_path / "p.npy", reference_pile(0).z)
    with pytest.raises(InputError, match="a .npy file holds one pile"):
        PileSource(seed=None, path=str(tmp_path / "p.npy"), index=0).load()
    import zarr

    arr = zarr.create_array(str(tmp_path / "one.zarr"), shape=(180, 320), dtype="float32")
    arr[...] = reference_pile(0).z
    arr.attrs["origin"] = list(reference_pile(0).origin)
    with pytest.raises(InputError, match="holds one pile"):
        PileSource(seed=None, path=str(tmp_path / "one.zarr"), index=0).load()


def test_seed_piles_keep_their_search_keys():
    """A pile without an index is recorded without one, so finished
    searches' keys (and their reuse) do not change."""
    assert "index" not in ScenarioRecord.of(SearchSettings()).to_json()["pile"]


def test_job_file_pile_index(piles):
    path, _ = piles
    job = parse_job({"horizon": 2, "sweep": [{"piles": [
        {"path": str(path), "array": "executed", "index": 1}], "strategies": ["greedy"]}]})
    assert job.searches[0].pile.index == 1
    assert ScenarioRecord.of(job.searches[0]).to_json()["pile"]["index"] == 1
    for bad in ("1", 1.5, True):
        with pytest.raises(InputError, match="index must be a whole number"):
            parse_job({"horizon": 2, "sweep": [{"piles": [
                {"path": str(path), "array": "executed", "index": bad}]}]})


def test_cli_simulates_from_a_pile_of_a_plan(piles):
    path, z = piles
    r = wlplan("simulate", "--pile", str(path), "--array", "predicted", "--index", "1",
                "--candidate", "0", "--json")
    assert r.returncode == 0, r.stderr
    from wlplan.models.heightfield import Heightfield

    hf = Heightfield(z[1], reference_pile(0).origin, reference_pile(0).cell)
    want = simulate(hf, listup(hf)[0], (1.0, 0.0, 0.5, 0.5))
    assert json.loads(r.stdout)["mass_kg"] == pytest.approx(want.mass)
    r = wlplan("simulate", "--seed", "0", "--index", "1")
    assert r.returncode == 2 and "--index picks a pile inside a Zarr --pile store" in r.stderr
    r = wlplan("pile", "--pile", str(path), "--array", "executed", "--out", "x.png")
    assert r.returncode == 2 and "pick one with --index K" in r.stderr
