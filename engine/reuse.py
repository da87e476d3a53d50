"""Finished searches are not replayed: a search's key, and its finished record in OUT.

A search's key is a digest of everything its stored result depends on; a rerun into
the same OUT reads back every search whose ``results.json`` carries the same key (and
whose piles and plots are there) instead of running it again.
"""

from __future__ import annotations

import logging
from pathlib import Path

from wlplan.engine.cache import state_hash
from wlplan.engine.records import ScenarioRecord, SearchRecord
from wlplan.engine.results import PLOT_FILES
from wlplan.models.digest import spec_digest
from wlplan.models.errors import InputError
from wlplan.models.simulator import SIM_VERSION

log = logging.getLogger(__name__)

# Bump when a change to the search, execution or record would make a stored result
# differ from what this code computes: finished searches are then run again.
SEARCH_VERSION = "search-1"


def search_key(spec, hf, model_id: str, vturn_id: str, *, plots: bool) -> str:
    """SHA-256 of everything a search's stored result depends on: its SearchSettings
    ``spec``, the initial pile ``hf``, the world model, the V-turn table, the simulator,
    the outputs asked for and this code's :data:`SEARCH_VERSION`."""
    what = {"version": SEARCH_VERSION, "label": spec.label,
            "scenario": ScenarioRecord.of(spec).to_json(),
            "pile_state": state_hash(hf), "strategy": spec.strategy, "depth": spec.depth,
            "closed_loop": spec.closed_loop, "save_piles": spec.save_piles, "plots": plots,
            "model": model_id, "vturn": vturn_id, "simulator": SIM_VERSION}
    return spec_digest(what)


def finished(out: Path, spec, key: str, *, plots: bool) -> SearchRecord | None:
    """The stored record of this exact search if it finished in ``out``, else None.

    results.json is written last (atomically), after the search's piles and plots,
    so a record with the right key means the search's outputs are complete. A
    damaged one is reported and the search runs again.
    """
    folder = out / spec.label
    path = folder / "results.json"
    if not path.exists():
        return None
    try:
        rec = SearchRecord.read(path)
    except InputError as exc:
        log.warning("%s; running the search again", exc)
        return None
    if rec.search_key != key or len(rec.cycles) != spec.horizon:
        return None  # another search's result (the job, model or table changed)
    wanted = ([folder / "piles.zarr"] if spec.save_piles or plots else []) + (
        [folder / name for name in PLOT_FILES] if plots else [])
    return rec if all(p.exists() for p in wanted) else None
