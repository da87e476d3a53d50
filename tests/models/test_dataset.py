"""Damaged, foreign and unwritable dataset stores: one InputError each, nothing written."""

import os
import shutil

import numpy as np
import pytest
import wlplan.models.dataset as dataset
from wlplan.models.dataset import DatasetSpec, generate, load
from wlplan.models.errors import InputError

SPEC = DatasetSpec(samples=6, seed=0, per_pile=2)  # 3 piles, one 2-row chunk each


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "t.zarr"
    generate(path, SPEC, workers=1, progress=False)
    return path


@pytest.fixture
def copy(store, tmp_path):
    path = tmp_path / "k.zarr"
    shutil.copytree(store, path)
    return path


def _snapshot(path):
    """{relative path: bytes} of every file under path (a folder or a file)."""
    if path.is_file():
        return {".": path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()}


def _rewrite(path, name, data):
    import zarr

    g = zarr.open_group(str(path), mode="a")
    del g[name]
    arr = g.create_array(name, shape=data.shape, chunks=(2, *data.shape[1:]), dtype=data.dtype)
    arr[...] = data


def _damage(path, how):
    if how == "cut chunk":
        os.truncate(path / "h_phi/c/1/0/0", 20)
    elif how == "garbled done":
        (path / "done/c/1").write_bytes(b"garbage")
    elif how == "missing chunk":
        (path / "h_phi/c/1/0/0").unlink()
    elif how == "missing array":
        shutil.rmtree(path / "mtw")
    elif how == "missing done":
        shutil.rmtree(path / "done")
    elif how == "broken root json":
        (path / "zarr.json").write_text("{")
    elif how == "broken array json":
        (path / "pose/zarr.json").write_text("{")
    elif how == "wrong shape":
        _rewrite(path, "h_psi", np.zeros((6, 20, 20), np.float32))
    elif how == "wrong dtype":
        _rewrite(path, "pile", np.zeros(6, np.float64))
    elif how == "short array":
        _rewrite(path, "mtw", np.ones((4, 3)))
    elif how in ("nan", "inf"):
        import zarr

        g = zarr.open_group(str(path), mode="a")
        g["mtw" if how == "nan" else "h_phi"][3, 0] = np.nan if how == "nan" else np.inf


LOAD_CASES = {
    "cut chunk": "field h_phi cannot be read .*Zstd",
    "garbled done": "field done cannot be read",
    "missing chunk": "field h_phi is missing 1 of 3 chunks",
    "missing array": r"not a wlplan dataset \(no mtw\)",
    "missing done": r"not a wlplan dataset \(no done\)",
    "broken root json": "not a readable Zarr store",
    "broken array json": "field pose cannot be read",
    "wrong shape": r"field h_psi is float32 \[6, 20, 20\], expected float32 \[6, 36, 36\]",
    "wrong dtype": "field pile is float64 .* expected int64",
    "short array": r"field mtw is float64 \[4, 3\], expected float64 \[6, 3\]",
    "nan": "field mtw holds NaN or inf in 1 samples",
    "inf": "field h_phi holds NaN or inf in 1 samples",
}


@pytest.mark.parametrize("how", LOAD_CASES)
def test_load_refuses_a_damaged_store(copy, how):
    _damage(copy, how)
    with pytest.raises(InputError, match=LOAD_CASES[how]) as exc:
        load(copy)
    assert str(copy) in str(exc.value) and "\n" not in str(exc.value)


RESUME_CASES = {
    "garbled done": "field done cannot be read",
    "missing array": r"no mtw",
    "missing done": r"no done",
    "broken root json": "cannot read the Zarr store",
    "broken array json": "field pose cannot be read",
    "wrong shape": "field h_psi is float32",
    "wrong dtype": "field pile is float64",
    "short array": "field mtw is float64",
}


@pytest.mark.parametrize("how", RESUME_CASES)
def test_resume_refuses_a_damaged_store_and_leaves_it(copy, how):
    _damage(copy, how)
    before = _snapshot(copy)
    with pytest.raises(InputError, match=RESUME_CASES[how]):
        generate(copy, SPEC, workers=1, progress=False)
    assert _snapshot(copy) == before


def test_resume_recomputes_a_pile_whose_chunk_is_missing(store, copy):
    _damage(copy, "missing chunk")
    assert generate(copy, SPEC, workers=1, progress=False) == 1  # was 0: "complete"
    want, got = load(store), load(copy)
    assert all(np.array_equal(want[k], got[k]) for k in want)


@pytest.mark.parametrize("kind", ["file", "under a file", "array store", "foreign folder"])
def test_out_that_is_not_a_dataset_is_refused_untouched(store, tmp_path, kind):
    import zarr

    if kind == "file":
        out = tmp_path / "f.zarr"
        out.write_text("precious")
        match = "exists and is not a wlplan dataset"
    elif kind == "under a file":
        (tmp_path / "f.zarr").write_text("precious")
        out = tmp_path / "f.zarr" / "x.zarr"
        match = "f.zarr exists and is not a folder"
    elif kind == "array store":
        out = tmp_path / "a.zarr"
        zarr.create_array(str(out), shape=(3,), dtype="f4")[...] = 1.0
        match = "exists and is not a wlplan dataset"
    else:
        out = tmp_path / "mine.zarr"
        out.mkdir()
        (out / "notes.txt").write_text("precious")
        match = "exists and is not a wlplan dataset"
    before = {p.name: _snapshot(p) for p in tmp_path.iterdir()}
    with pytest.raises(InputError, match=match):
        generate(out, SPEC, workers=1, progress=False)
    assert {p.name: _snapshot(p) for p in tmp_path.iterdir()} == before  # no zarr.json, no temp


@pytest.mark.skipif(not os.path.isdir("/sys/kernel"), reason="needs Linux sysfs")
def test_out_in_an_unwritable_place_is_an_input_error():
    with pytest.raises(InputError, match="cannot create dataset /sys/kernel/n.zarr"):
        generate("/sys/kernel/n.zarr", SPEC, workers=1, progress=False)


def test_an_empty_folder_becomes_the_store(store, tmp_path):
    out = tmp_path / "e.zarr"
    out.mkdir()
    assert generate(out, SPEC, workers=1, progress=False) == 3
    assert np.array_equal(load(out)["mtw"], load(store)["mtw"])
    assert [p.name for p in tmp_path.iterdir()] == ["e.zarr"]


class _Pool(dataset.ProcessPoolExecutor):
    sizes: list = []

    def __init__(self, max_workers):
        _Pool.sizes.append(max_workers)
        super().__init__(max_workers=max_workers)


def test_workers_are_capped_by_the_work_and_bounded(tmp_path, monkeypatch):
    monkeypatch.setattr(dataset, "ProcessPoolExecutor", _Pool)
    _Pool.sizes = []
    spec = DatasetSpec(samples=2, seed=0, per_pile=1)
    assert generate(tmp_path / "w.zarr", spec, workers=8, progress=False) == 2
    assert generate(tmp_path / "w.zarr", spec, workers=8, progress=False) == 0
    assert _Pool.sizes == [2]  # two piles: two processes, and none when nothing is left
    with pytest.raises(InputError, match="workers must be in 1"):
        generate(tmp_path / "x.zarr", spec, workers=4 * (os.cpu_count() or 1) + 1,
                 progress=False)
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.parametrize("windows", [None, {"phi": [52, 5.2, 0.8], "psi": [36, 3.6, 0.6]}],
                         ids=["unrecorded", "phi window elsewhere"])
def test_a_store_cut_at_other_windows_is_refused_and_left(copy, windows):
    import zarr

    g = zarr.open_group(str(copy), mode="a")
    if windows is None:
        del g.attrs["windows"]
    else:
        g.attrs["windows"] = windows
    before = _snapshot(copy)
    with pytest.raises(InputError, match="regenerate it with `wlplan dataset`") as exc:
        load(copy)
    assert str(copy) in str(exc.value) and "\n" not in str(exc.value)
    assert ("of an earlier placement" if windows is None else "0.8") in str(exc.value)
    with pytest.raises(InputError, match="holds a different dataset"):
        generate(copy, SPEC, workers=1, progress=False)
    assert _snapshot(copy) == before
