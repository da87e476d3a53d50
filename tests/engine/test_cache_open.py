"""Opening a state cache: what is not one (or is damaged) is refused untouched, and a
damaged index costs its bad lines, not a traceback."""

import json
import logging
import warnings

import numpy as np
import pytest
from wlplan.engine.cache import CACHE_FORMAT, StateCache
from wlplan.models.candidates import Candidates
from wlplan.models.errors import InputError
from wlplan.models.pile import reference_pile


def _cands(v):
    return Candidates(np.full((2, 3), v), np.zeros((2, 4)), np.full((2, 3), v), np.zeros((2, 4)))


def _store(path):
    """A tiny finished store: one evals entry and one children entry, flushed."""
    c = StateCache(path)
    c.put_eval("a" * 64, _cands(1.0))
    c.put_child("b" * 64, reference_pile(0))
    c.flush()
    return path


def _snapshot(root):
    """Every path under ``root`` with its bytes (None for a folder)."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def _plain(tmp_path):
    d = tmp_path / "notes"
    d.mkdir()
    (d / "readme.txt").write_text("mine\n")
    return d, "is not a wlplan state cache (a folder without zarr.json, holding readme.txt)"


def _results(tmp_path):
    d = tmp_path / "results"
    d.mkdir()
    (d / "job.json").write_text("{}")
    (d / "seed-0").mkdir()
    (d / "seed-0" / "search.json").write_text("{}")
    _store(d / "cache.zarr")
    return d, f"the cache of that results folder is {d / 'cache.zarr'}"


def _array(tmp_path):
    import zarr

    zarr.create_array(store=str(tmp_path / "a.zarr"), shape=(2, 2), dtype="f4")
    return tmp_path / "a.zarr", "is a Zarr array, not a wlplan state cache; use another --cache"


def _foreign_group(tmp_path):
    import zarr

    g = zarr.open_group(str(tmp_path / "piles.zarr"), mode="w")
    g.create_array("pile", shape=(2, 2), dtype="f4")
    return tmp_path / "piles.zarr", "is not a wlplan state cache (a Zarr group holding pile)"


def _other_format(tmp_path):
    import zarr

    zarr.open_group(str(tmp_path / "o.zarr"), mode="w").attrs["format"] = "something-else"
    return tmp_path / "o.zarr", "is not a wlplan state cache (format 'something-else')"


def _garbled_group(tmp_path):
    store = _store(tmp_path / "c.zarr")
    (store / "evals" / "zarr.json").write_text("{garbled")
    return store, "is damaged (JSONDecodeError"


def _garbled_root(tmp_path):
    d = tmp_path / "d.zarr"
    d.mkdir()
    (d / "zarr.json").write_bytes(b"\xff\xfe{not json")
    return d, "is damaged ("


@pytest.mark.parametrize("make", [_plain, _results, _array, _foreign_group, _other_format,
                                  _garbled_group, _garbled_root])
def test_a_folder_that_is_not_a_cache_is_refused_byte_identical(make, tmp_path):
    path, message = make(tmp_path)
    before = _snapshot(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # zarr's multi-line warnings must not escape
        with pytest.raises(InputError, match="use another --cache") as err:
            StateCache(path)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert _snapshot(path) == before


def test_run_with_a_results_folder_as_cache_is_one_line_and_writes_nothing(tmp_path, capsys,
                                                                           monkeypatch):
    from wlplan.engine.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    path, message = _results(tmp_path)
    before = _snapshot(path)
    assert main(["run", "job.toml", "--out", "out", "--cache", str(path), "--workers", "0",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wlplan run: error: ") and message in err
    assert err.count("\n") == 1 and "Warning" not in err
    assert _snapshot(path) == before and not (tmp_path / "out").exists()


def test_absent_or_empty_folders_become_caches_and_old_stores_stay_readable(tmp_path):
    import zarr

    for path in (tmp_path / "new" / "c.zarr", tmp_path / "empty"):
        if path.name == "empty":
            path.mkdir()
        StateCache(path)
        meta = json.loads((path / "zarr.json").read_text())
        assert meta["attributes"]["format"] == CACHE_FORMAT
        assert (path / "evals").is_dir() and (path / "children").is_dir()
    # a store without the format attribute, holding only the cache's groups, is accepted
    old = _store(tmp_path / "old.zarr")
    root = zarr.open_group(str(old), mode="a")
    root.attrs.clear()
    assert "format" not in json.loads((old / "zarr.json").read_text()).get("attributes", {})
    again = StateCache(old)
    assert np.array_equal(again.get_eval("a" * 64).to_rows(), _cands(1.0).to_rows())
    assert json.loads((old / "zarr.json").read_text())["attributes"]["format"] == CACHE_FORMAT


def test_a_store_of_another_wlplan_version_is_refused_untouched(tmp_path, capsys):
    import zarr

    store = _store(tmp_path / "c.zarr")
    zarr.open_group(str(store), mode="a").attrs["format"] = "wlplan-cache-1"
    before = _snapshot(store)
    with pytest.raises(InputError, match="another wlplan version .*'wlplan-cache-1'.*delete it"):
        StateCache(store)
    assert _snapshot(store) == before
    from wlplan.engine.cli import main

    assert main(["cache", str(store)]) == 0  # its size is still shown, untouched
    assert "of another wlplan version" in capsys.readouterr().out
    assert _snapshot(store) == before


def test_a_rerun_over_an_older_versions_cache_is_one_line_and_changes_nothing(tmp_path, capsys,
                                                                               monkeypatch):
    """A results folder from another wlplan version: its own cache.zarr is refused before
    Ray starts or anything is written, the earlier run's files as they were."""
    import zarr
    from wlplan.engine.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\nsave_piles = false\n'
                                       '[[sweep]]\npiles = [0]\nstrategies = ["greedy"]\n')
    (tmp_path / "out").mkdir()
    store = _store(tmp_path / "out" / "cache.zarr")
    zarr.open_group(str(store), mode="a").attrs["format"] = "wlplan-cache-1"
    (tmp_path / "out" / "job.toml").write_text("# the earlier run's job\n")
    before = _snapshot(tmp_path / "out")
    assert main(["run", "job.toml", "--out", "out", "--workers", "0", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wlplan run: error: ") and "another wlplan version" in err
    assert err.count("\n") == 1
    assert _snapshot(tmp_path / "out") == before


def test_binary_junk_in_the_index_is_skipped_and_counted_once(tmp_path, caplog, capsys):
    from wlplan.engine.cli import main

    store = _store(tmp_path / "c.zarr")
    with open(store / "index.jsonl", "ab") as f:
        f.write(b"\xff\xfe garbage\n\x80\x81\nnot json\n")
    with caplog.at_level(logging.WARNING, logger="wlplan.engine.cache"):
        c = StateCache(store)
    assert np.array_equal(c.get_eval("a" * 64).to_rows(), _cands(1.0).to_rows())
    assert c.get_child("b" * 64, reference_pile(0)) is not None
    skipped = [r.getMessage() for r in caplog.records if "damaged line" in r.getMessage()]
    assert skipped == [f"skipping 3 damaged lines of {store / 'index.jsonl'}"]
    assert main(["cache", str(store)]) == 0
    assert "MB" in capsys.readouterr().out
    assert main(["cache", str(store), "--prune-mb", "0"]) == 0
    assert "removed 2 segments" in capsys.readouterr().out


def test_run_fresh_over_a_store_with_binary_junk_in_its_index(tmp_path, monkeypatch):
    from wlplan.engine.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    argv = ["run", "job.toml", "--out", "out", "--workers", "0", "--quiet"]
    assert main(argv) == 0
    with open(tmp_path / "out" / "cache.zarr" / "index.jsonl", "ab") as f:
        f.write(b"\xff\xfe garbage\n")
    assert main([*argv, "--fresh"]) == 0
