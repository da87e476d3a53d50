"""Outputs are written whole or not at all; bad output paths and piles fail in one line."""

import json
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import zarr
from wlplan.engine import results
from wlplan.engine.results import PLOT_FILES, write_heightfields, write_json, write_search_outputs
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield

from tests.cli import wlplan


def _umask() -> int:
    mask = os.umask(0o22)
    os.umask(mask)
    return mask


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def fake_plots(monkeypatch):
    """The three plot functions write their name (no matplotlib); ``fail`` makes one raise."""
    from wlplan.engine import plots

    state = {"fail": None, "tag": b"old"}

    def fake(name):
        def draw(*args, **kw):
            target = next(a for a in args if hasattr(a, "write"))  # the PNG's buffer
            if state["fail"] == name:
                raise OSError(28, "No space left on device", name)
            target.write(state["tag"] + name.encode())
        return draw

    for name in ("plot_pile", "plot_subtasks", "plot_dig_sequence"):
        monkeypatch.setattr(plots, name, fake(name))
    return state


def _record(data: dict):
    """A stand-in for a SearchRecord: what write_search_outputs reads of one."""
    return SimpleNamespace(pile=data["pile"], strategy=data["strategy"], to_json=lambda: data)


def _search(level: float):
    """A stand-in for one finished search, heights ``level`` m."""
    hf = Heightfield(np.full((4, 5), level), (0.0, 0.0), 0.1)
    executed = [SimpleNamespace(after=hf)]
    rec = _record({"pile": f"p{level}", "strategy": "greedy", "q": level})
    return rec, hf, SimpleNamespace(states=[hf, hf]), executed, SimpleNamespace(
        region=None, receiver=None)


def test_search_outputs_keep_the_layout_and_the_umask_mode(tmp_path, fake_plots):
    write_search_outputs(tmp_path, *_search(1.0))
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["results.json", "piles.zarr", *PLOT_FILES])  # nothing left over
    assert json.loads((tmp_path / "results.json").read_text())["pile"] == "p1.0"
    # mkstemp made it 0600 while the plots were 0644
    assert (tmp_path / "results.json").stat().st_mode & 0o777 == 0o666 & ~_umask()


def test_stale_staging_folders_of_a_killed_write_are_removed(tmp_path, fake_plots):
    """A write killed mid-way leaves hidden staging/set-aside folders; the next write
    removes those older than STALE_S, and leaves fresh ones (another process's)."""
    import os
    import time

    from wlplan.engine.results import STALE_S

    old, fresh = tmp_path / ".staging-dead.tmp", tmp_path / ".staging-live.tmp"
    aside = tmp_path / ".piles.zarr.old-dead"
    for p in (old, fresh, aside):
        (p / "new").mkdir(parents=True)
    t = time.time() - STALE_S - 60
    os.utime(old, (t, t))
    os.utime(aside, (t, t))
    write_search_outputs(tmp_path, *_search(1.0))
    assert not old.exists() and not aside.exists() and fresh.exists()


@pytest.mark.parametrize("fail", ["plot_pile", "plot_subtasks", "plot_dig_sequence",
                                  "results.json"])
def test_a_failed_search_write_leaves_the_previous_outputs(tmp_path, fake_plots, fail):
    (tmp_path / "notes.txt").write_text("mine")
    write_search_outputs(tmp_path, *_search(1.0))
    before = _snapshot(tmp_path)
    fake_plots["tag"] = b"new"
    rec, *rest = _search(2.0)
    if fail == "results.json":
        rec.to_json()["q"] = float("inf")  # refused by write_json after everything else moved in
    else:
        fake_plots["fail"] = fail
    with pytest.raises((OSError, ValueError)):
        write_search_outputs(tmp_path, rec, *rest)
    assert _snapshot(tmp_path) == before  # piles.zarr included: no mix of two runs
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["notes.txt", "results.json", "piles.zarr", *PLOT_FILES])


def test_an_output_in_the_way_is_refused_before_anything_is_written(tmp_path, fake_plots):
    write_search_outputs(tmp_path, *_search(1.0))
    (tmp_path / "cycles.png").unlink()
    (tmp_path / "cycles.png").mkdir()
    before = _snapshot(tmp_path)
    with pytest.raises(InputError, match="cycles.png exists and is a folder"):
        write_search_outputs(tmp_path, *_search(2.0))
    assert _snapshot(tmp_path) == before


def test_write_json_is_strict_and_leaves_no_temp_file(tmp_path):
    path = tmp_path / "r.json"
    write_json(path, {"a": 1})
    with pytest.raises(ValueError, match="not written"):
        write_json(path, {"a": float("nan")})
    (tmp_path / "d.json").mkdir()
    with pytest.raises(OSError):
        write_json(tmp_path / "d.json", {"a": 1})  # os.replace onto a folder fails
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.json", "r.json"]
    assert json.loads(path.read_text()) == {"a": 1}


def test_write_heightfields_keeps_the_old_store_if_the_swap_fails(tmp_path, monkeypatch):
    path = tmp_path / "piles.zarr"
    hf = Heightfield(np.ones((4, 5)), (0.0, 0.0), 0.1)
    write_heightfields(path, {"executed": [hf]}, hf.origin, hf.cell)
    real = os.replace

    def failing(src, dst):
        if Path(dst) == path and Path(src).name.endswith(".tmp"):  # the new store only
            raise OSError(5, "Input/output error", str(dst))
        return real(src, dst)

    monkeypatch.setattr(results.os, "replace", failing)
    with pytest.raises(OSError):
        write_heightfields(path, {"executed": [hf, hf]}, hf.origin, hf.cell)
    monkeypatch.undo()
    assert zarr.open_group(str(path), mode="r")["executed"].shape == (1, 4, 5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["piles.zarr"]
    write_heightfields(path, {"executed": [hf, hf]}, hf.origin, hf.cell)  # replaces it
    assert zarr.open_group(str(path), mode="r")["executed"].shape == (2, 4, 5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["piles.zarr"]


# --- piles in Zarr stores ------------------------------------------------------------


def _store(tmp_path, name="h.zarr"):
    from wlplan.models.pile import reference_pile

    z = reference_pile(0).z.astype(np.float32)
    path = tmp_path / name
    a = zarr.create_array(str(path), shape=z.shape, chunks=(90, 160), dtype="float32")
    a[...] = z
    return path


def _chunks(path):
    return sorted(p for p in (path / "c").rglob("*") if p.is_file())


def test_a_store_with_a_damaged_chunk_is_refused(tmp_path):
    from wlplan.engine.piles import PileSource

    path = _store(tmp_path)
    assert PileSource(seed=None, path=str(path)).load().z.shape == (180, 320)
    chunk = _chunks(path)[0]
    data = chunk.read_bytes()
    chunk.write_bytes(data[:20])
    with pytest.raises(InputError, match="damaged data"):
        PileSource(seed=None, path=str(path)).load()
    chunk.unlink()  # Zarr's encoding of an all-fill chunk: read as the fill value, 0 m
    z = PileSource(seed=None, path=str(path)).load().z
    assert (z[:90, :160] == 0).all() and z.max() > 0


def test_a_damaged_store_is_one_line_in_every_command(tmp_path):
    path = _store(tmp_path)
    chunk = _chunks(path)[0]
    chunk.write_bytes(chunk.read_bytes()[:20])
    for args in (["simulate", "--pile", str(path)],
                 ["pile", "--pile", str(path), "--out", str(tmp_path / "p.png")],
                 ["plan", "--model", "oracle", "--cycles", "1", "--pile", str(path),
                  "--out", str(tmp_path / "run")]):
        r = wlplan(*args)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert f"Zarr store {path}: damaged data" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.zarr"]


def test_a_missing_array_is_named_with_the_arrays_there(tmp_path):
    from wlplan.engine.piles import PileSource

    g = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    g.create_array("h", shape=(180, 320), dtype="float32")[...] = 0.0
    with pytest.raises(InputError, match="has no array 'nope'; arrays in it: h"):
        PileSource(seed=None, path=str(tmp_path / "g.zarr"), array="nope").load()
    with pytest.raises(InputError, match="single Zarr array, not a group"):
        PileSource(seed=None, path=str(_store(tmp_path)), array="nope").load()


# --- bad arguments -----------------------------------------------------------------


def test_huge_weights_are_refused_in_the_scenario():
    from wlplan.engine.settings import MAX_WEIGHT, SearchSettings

    with pytest.raises(InputError, match=r"weights must be 3 numbers in \[0, 1e\+06\]"):
        SearchSettings(weights=(1e308, 1e308, 1e308))
    assert SearchSettings(weights=(MAX_WEIGHT, 0.0, 1.0)).weights == (MAX_WEIGHT, 0.0, 1.0)


@pytest.mark.parametrize(
    "args, message",
    [
        # every cost was inf, and results.json held the non-JSON token Infinity
        (["plan", "--weights", "1e308", "1e308", "1e308"], "weights must be 3 numbers"),
        # used to build the whole V-turn table first, then crash saving it
        (["plan", "--region", "0", "0.5", "1", "1.5", "--cache-dir", "file"],
         "--cache-dir file: file exists and is not a folder"),
        (["plan", "--out", "/proc/wlplan-x"], "cannot write in /proc"),
        (["pile", "--out", "dir.png"], "--out dir.png is a folder"),
        (["pile", "--out", "file/x.png"], "file exists and is not a folder"),
        (["pile", "--out", "/proc/x.png"], "--out /proc/x.png: cannot write in /proc"),
        # used to print the x coordinate with 309 digits
        (["simulate", "--dig", "1e308", "0", "0"], "dig pose (1e+308, 0) is off the map"),
        (["simulate", "--pile", "flat.npy"], "no dig candidates in the dig region"),
    ],
)
def test_bad_outputs_and_arguments_are_one_line_exit_2(tmp_path, args, message):
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir.png").mkdir()
    np.save(tmp_path / "flat.npy", np.zeros((180, 320)))
    before = sorted(p.name for p in tmp_path.iterdir())
    if args[0] == "plan":
        args = [*args[:1], "--model", "oracle", "--cycles", "1", *args[1:]]
        if "--out" not in args:
            args += ["--out", "run"]
    r = wlplan(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_an_oserror_on_an_output_says_cannot_write(tmp_path, monkeypatch, capsys):
    from wlplan.engine import plots
    from wlplan.engine.cli import main

    out = tmp_path / "p.png"

    def full(hf, path, **kw):
        raise FileNotFoundError(2, "No such file or directory", str(path))

    monkeypatch.setattr(plots, "plot_pile", full)
    assert main(["pile", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    # the temp file beside the PNG counts as the output; it was "file not found" before
    assert err.startswith(f"wlplan pile: error: cannot write {tmp_path}/.p.png.")
    assert "No such file or directory" in err and "file not found" not in err
    assert not list(tmp_path.iterdir())
