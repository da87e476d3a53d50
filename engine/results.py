"""Results folders, each output written whole or not at all (SPEC §5).

A job's OUT holds ``job.json`` (``engine.summary``), ``job.toml`` (the job file, to rerun
it), the state cache ``cache.zarr``, V-turn tables for other sites in ``vturn_cache``
and one folder per search (its label); a search's folder holds ``results.json`` (an
``engine.records.SearchRecord``), the per-cycle heightfields ``piles.zarr`` and, with
plots, three PNGs.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from wlplan.models.atomic import atomic_path, write_text

PLOT_FILES = ("pile_after_5.png", "cycles.png", "dig_sequence.png")  # per search, with plots


def write_json(path: Path, data: dict) -> None:
    """Atomic write: a reader sees the old file or the new one, never half of one.

    Strict JSON: a NaN or inf anywhere in ``data`` is a ValueError and nothing is
    written (Python would otherwise write the non-standard tokens NaN/Infinity).
    """
    path = Path(path)
    try:
        text = json.dumps(data, indent=1, allow_nan=False)
    except ValueError as exc:
        raise ValueError(f"{path} not written: {exc}") from None
    write_text(path, text)


def write_heightfields(path: Path, arrays: dict[str, list], origin, cell: float) -> None:
    """Per-cycle heightfields [N+1, ny, nx] float32 into a Zarr store, written atomically."""
    import zarr

    with atomic_path(path, folder=True) as tmp:
        root = zarr.open_group(str(tmp), mode="w")
        for name, states in arrays.items():
            z = np.stack([h.z for h in states]).astype(np.float32)
            a = root.create_array(name, shape=z.shape, dtype="float32",
                                  chunks=(1, *z.shape[1:]))
            a[...] = z
            a.attrs.update({"origin": list(origin), "cell_m": cell, "axis0": "cycle (0 = H_1)"})


# What OUT holds besides the searches' folders: name -> whether it is a folder
_JOB_OUTPUTS = {"job.json": False, "job.toml": False, "cache.zarr": True, "vturn_cache": True}


def check_job_outputs(out: Path, labels, *, own_cache: bool) -> None:
    """Refuse, before any work, an output in OUT that nothing could replace: a file where
    a folder goes or the reverse (found only after hours of compute otherwise).
    ``labels``: the searches' folders; ``own_cache``: the run keeps its cache in OUT."""
    from wlplan.models.errors import InputError

    for name, folder in _JOB_OUTPUTS.items():
        if name == "cache.zarr" and not own_cache:
            continue  # --cache elsewhere: OUT/cache.zarr is not this run's
        p = out / name
        if os.path.lexists(p) and p.is_dir() != folder:
            raise InputError(f"{p} exists and is {'not ' if folder else ''}a folder; move it "
                             "aside")
    for label in labels:
        rel = Path(label)
        for part in [*reversed(rel.parents)][1:] + [rel]:  # seed-0, seed-0/N15, ...
            p = out / part
            if os.path.lexists(p) and not p.is_dir():
                raise InputError(f"{p} exists and is not a folder (the results of "
                                 f"{label} go there); move it aside")
        check_search_outputs(out / label)


def save_search(folder: Path, rec, hf, result, executed, settings, *, plots: bool,
                pngs: dict[str, bytes] | None = None) -> None:
    """Write one finished search into ``folder``: ``rec`` (its SearchRecord) last, after
    its heightfields (if ``settings.save_piles``) and, with ``plots``, its PNGs: ``pngs``
    where they were drawn already (:func:`draw_search_plots`), else drawn here."""
    if plots:  # with plots, the heightfields are always kept
        write_search_outputs(folder, rec, hf, result, executed, settings, pngs=pngs)
        return
    if settings.save_piles:
        write_heightfields(folder / "piles.zarr",
                           {"predicted": result.states,
                            "executed": [hf] + [e.after for e in executed]},
                           hf.origin, hf.cell)
    write_json(folder / "results.json", rec.to_json())


def check_search_outputs(out: Path) -> None:
    """Refuse, before any work, an output of one search that is in the way (a folder
    where a file goes, or the reverse): nothing could replace it."""
    from wlplan.models.errors import InputError

    out = Path(out)
    for name in ("results.json", *PLOT_FILES):
        if (out / name).is_dir():
            raise InputError(f"{out / name} exists and is a folder, not a file")
    piles = out / "piles.zarr"
    if os.path.lexists(piles) and not piles.is_dir():
        raise InputError(f"{piles} exists and is not a folder (a Zarr store)")


def draw_search_plots(rec, hf, executed, settings) -> dict[str, bytes]:
    """The three plots of one search (``PLOT_FILES``) as PNG bytes: the pile after five
    executed loadings, the per-cycle subtasks and the dig sequence."""
    import io

    from wlplan.engine.plots import plot_dig_sequence, plot_pile, plot_subtasks

    states = [hf] + [e.after for e in executed]
    after = min(5, len(executed))
    bufs = {name: io.BytesIO() for name in PLOT_FILES}
    pile_png, cycles_png, sequence_png = bufs.values()
    plot_pile(states[after], pile_png, region=settings.region, receiver=settings.receiver,
              title=f"{rec.pile} after {after} loadings ({rec.strategy}, executed)")
    plot_subtasks(rec, cycles_png)
    plot_dig_sequence(hf, rec, sequence_png, region=settings.region,
                      receiver=settings.receiver)
    return {name: b.getvalue() for name, b in bufs.items()}


def write_search_outputs(out: Path, rec, hf, result, executed, settings, *,
                         pngs: dict[str, bytes] | None = None) -> None:
    """results.json (``rec``, a SearchRecord), per-cycle heightfields (Zarr) and the
    three plots of one search (``pngs``, or drawn here: :func:`draw_search_plots`).

    All of it is made in a staging folder inside ``out`` and moved into place at the
    end, results.json last (atomically); a failure on the way puts back what was
    there, so ``out`` never holds parts of two runs. Other files in ``out`` are kept.
    """
    out = Path(out)
    check_search_outputs(out)
    out.mkdir(parents=True, exist_ok=True)
    _remove_stale(out)
    # inside ``out``: the same file system, so the final moves are renames; and no
    # results.json in it, so a staging folder left by a killed run is never read as one
    stage = Path(tempfile.mkdtemp(dir=out, prefix=".staging-", suffix=".tmp"))
    try:
        new, old = stage / "new", stage / "old"
        new.mkdir()
        old.mkdir()
        states = [hf] + [e.after for e in executed]
        write_heightfields(new / "piles.zarr", {"predicted": result.states, "executed": states},
                           hf.origin, hf.cell)
        if pngs is None:
            pngs = draw_search_plots(rec, hf, executed, settings)
        for name in PLOT_FILES:
            (new / name).write_bytes(pngs[name])
        _move_in(new, old, out, ("piles.zarr", *PLOT_FILES),
                 lambda: write_json(out / "results.json", rec.to_json()))
    finally:
        shutil.rmtree(stage, ignore_errors=True)


STALE_S = 3600.0  # a staging or set-aside folder this old belongs to no running write


def _remove_stale(out: Path) -> None:
    """Staging, temporary and set-aside folders a killed write left in ``out`` (hidden,
    never read as results). Only old ones: another process may be writing into ``out``
    now, and its folders live for seconds."""
    now = time.time()
    for p in [*out.glob(".*.tmp"), *out.glob(".*.old-*")]:
        try:
            if p.is_dir() and now - p.stat().st_mtime > STALE_S:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            continue


def _move_in(new: Path, old: Path, out: Path, names, last) -> None:
    """Move ``new/NAME`` to ``out/NAME`` for each name (what was there goes to
    ``old/NAME``), then call ``last``; if anything fails, undo the moves."""
    moved = []  # (name, whether an old one was set aside)
    try:
        for name in names:
            had = os.path.lexists(out / name)
            if had:
                os.replace(out / name, old / name)
            moved.append((name, had))
            os.replace(new / name, out / name)
        last()
    except BaseException:
        for name, had in reversed(moved):
            # best effort: a failed undo must not hide the error that caused it
            with contextlib.suppress(OSError):
                if not os.path.lexists(new / name) and os.path.lexists(out / name):
                    os.replace(out / name, new / name)
                if had:
                    os.replace(old / name, out / name)
        raise
