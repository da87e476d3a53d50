"""Result records (SPEC §5): JSON per (pile, strategy, depth), heightfields in Zarr."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from wlplan.engine.execute import Executed
from wlplan.engine.search import Plan
from wlplan.models.atomic import atomic_path, write_text
from wlplan.models.scenario import DUMP_TIME, load_cost
from wlplan.models.simulator import SIM_VERSION

SUBTASKS = ("load", "vturn1", "vturn2", "dump")
PLOT_FILES = ("pile_after_5.png", "cycles.png", "dig_sequence.png")  # per search, with plots


def _split(load: np.ndarray, vturn: np.ndarray) -> dict:
    """M/T/W of one cycle by subtask, SI units."""
    return {
        "load": {"M_kg": float(load[0]), "T_s": float(load[1]), "W_J": float(load[2])},
        "vturn1": {"M_kg": 0.0, "T_s": float(vturn[0]), "W_J": float(vturn[1])},
        "vturn2": {"M_kg": 0.0, "T_s": float(vturn[2]), "W_J": float(vturn[3])},
        "dump": {"M_kg": 0.0, "T_s": DUMP_TIME, "W_J": 0.0},
    }


def _totals(cycles: list[dict], key: str) -> dict:
    tot = {s: {"M_kg": 0.0, "T_s": 0.0, "W_J": 0.0} for s in SUBTASKS}
    for c in cycles:
        for s in SUBTASKS:
            for q in ("M_kg", "T_s", "W_J"):
                tot[s][q] += c[key][s][q]
    tot["total"] = {q: sum(tot[s][q] for s in SUBTASKS) for q in ("M_kg", "T_s", "W_J")}
    return tot


def scenario_json(s) -> dict:
    """The ``scenario`` block of a result record: a SearchSettings' pile, site and objective."""
    pile = asdict(s.pile)
    if pile["index"] is None:  # an index is named only where one is given
        del pile["index"]
    return {"pile": pile, "receiver": {"x_m": s.receiver[0], "y_m": s.receiver[1],
                                       "theta_deg": math.degrees(s.receiver[2])},
            "region": asdict(s.region), "horizon": s.horizon, "weights": s.weights,
            "norm": asdict(s.norm)}


def record(*, settings, plan: Plan, executed: list[Executed], counters: dict,
           wall_s: float) -> dict:
    """The machine-readable result of one search (SPEC §5)."""
    cycles = []
    for n, (c, e) in enumerate(zip(plan.cycles, executed, strict=True)):
        cycles.append({
            "cycle": n + 1,
            "dig_pose": {"x_m": float(c.pose[0]), "y_m": float(c.pose[1]),
                         "theta_deg": math.degrees(float(c.pose[2]))},
            "a_load": [float(v) for v in c.a_load],
            "candidates": c.n_candidates,
            "predictions_requested": c.predictions,
            "q": c.q,
            "predicted": _split(c.load, c.vturn),
            "executed": _split(e.load, e.vturn),
        })
    def cost(key):
        return sum(float(load_cost(c[key]["load"]["M_kg"],
                                   sum(c[key][k]["T_s"] for k in SUBTASKS),
                                   sum(c[key][k]["W_J"] for k in SUBTASKS),
                                   weights=settings.weights, norm=settings.norm))
                   for c in cycles)

    return {
        "scenario": scenario_json(settings),
        "simulator": SIM_VERSION,  # the executed M, T, W come from this simulator
        "pile": settings.pile.label(),
        "seed": settings.pile.seed if settings.pile.path is None else None,
        "strategy": settings.strategy,
        "depth": settings.depth,
        "closed_loop": settings.closed_loop,
        "cycles": cycles,
        "totals": {"predicted": _totals(cycles, "predicted"),
                   "executed": _totals(cycles, "executed")},
        "objective": {"predicted": cost("predicted"), "executed": cost("executed")},
        "predictions": {"requested": counters["requested"], "computed": counters["computed"]},
        "expansions": {"requested": counters["expansions_requested"],
                       "computed": counters["expansions_computed"]},
        "wall_clock_s": wall_s,
    }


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


def write_search_outputs(out: Path, rec: dict, hf, result, executed, settings) -> None:
    """results.json, per-cycle heightfields (Zarr) and the three plots of one search.

    All of it is made in a staging folder inside ``out`` and moved into place at the
    end, results.json last (atomically); a failure on the way puts back what was
    there, so ``out`` never holds parts of two runs. Other files in ``out`` are kept.
    """
    from wlplan.engine.plots import plot_dig_sequence, plot_pile, plot_subtasks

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
        after = min(5, len(executed))
        pile_png, cycles_png, sequence_png = (new / name for name in PLOT_FILES)
        plot_pile(states[after], pile_png, region=settings.region,
                  receiver=settings.receiver,
                  title=f"{rec['pile']} after {after} loadings ({rec['strategy']}, executed)")
        plot_subtasks(rec, cycles_png)
        plot_dig_sequence(hf, rec, sequence_png, region=settings.region,
                          receiver=settings.receiver)
        _move_in(new, old, out, ("piles.zarr", *PLOT_FILES),
                 lambda: write_json(out / "results.json", rec))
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
