"""What a run plans with: the world model chosen by name, the V-turn table for its site."""

from __future__ import annotations

import math
from pathlib import Path

from wlplan.models.errors import InputError

MODELS = ("neural", "oracle")  # the shipped networks, or the simulator itself (exact, slow)
DEFAULT_MODEL = "neural"


def load_model(name: str):
    """The world model ``name`` (one of :data:`MODELS`)."""
    from wlplan.models.world_model import OracleWorldModel

    if name == "oracle":
        return OracleWorldModel()
    try:
        import torch
        from wlplan.models.neural import NeuralWorldModel, keep_heap_pages
    except ImportError:
        raise InputError("the neural world model is not installed; use model = 'oracle'") from None
    # Small batched nets run fastest on one thread (0.33 against 2.4+ ms per candidate on
    # a 2-core machine); parallelism comes from one worker process per core instead.
    torch.set_num_threads(1)
    keep_heap_pages()
    return NeuralWorldModel.load()


def model_handle(name: str):
    """What a coordinator whose workers run the model needs of ``name``: the shipped neural
    model as a ``NeuralModelHandle`` (its identity, hashed from the files; the workers
    load it), so this process never imports torch; the oracle as itself."""
    import importlib.util

    if name != "neural":
        return load_model(name)
    if importlib.util.find_spec("torch") is None:
        raise InputError("the neural world model is not installed; use model = 'oracle'")
    from wlplan.models.neural_files import NeuralModelHandle

    return NeuralModelHandle.shipped()


def vturn_table_for(site, cache_dir: Path, *, progress: bool = True):
    """The V-turn table for ``site``'s receiver and dig region (a SearchSettings): the
    shipped one, or one built once.

    A site other than the reference one gets its own table under ``cache_dir`` (keyed
    by its parameter hash), so the shipped table is never overwritten.
    """
    from wlplan.models.vturn_table import VTurnTable

    own = _own_table(site, cache_dir)
    if own is None:
        return VTurnTable.open_or_build(progress=progress)
    path, grid = own
    return VTurnTable.open_or_build(path, grid=grid, dump_pose=site.receiver,
                                    progress=progress)


def vturn_table_path(site, cache_dir: Path) -> Path | None:
    """Where ``vturn_table_for`` keeps this site's own table; None: the shipped one."""
    own = _own_table(site, cache_dir)
    return None if own is None else own[0]


def _own_table(site, cache_dir: Path):
    """(path, grid) of the table this site needs under ``cache_dir``, or None."""
    from wlplan.models.vturn import DEFAULT_PARAMS
    from wlplan.models.vturn_table import DEFAULT_GRID, TableGrid, table_hash

    if site.is_reference_site():
        return None
    r, g = site.region, DEFAULT_GRID
    step = (g.x[1] - g.x[0], g.y[1] - g.y[0])
    nx = max(2, int(math.ceil((r.x_max - r.x_min) / step[0])) + 1)
    ny = max(2, int(math.ceil((r.y_max - r.y_min) / step[1])) + 1)
    th = (math.degrees(g.theta[0]), math.degrees(g.theta[-1]), len(g.theta))
    grid = TableGrid.regular(x=(r.x_min, r.x_max, nx), y=(r.y_min, r.y_max, ny), theta_deg=th,
                             mass=(g.mass[0], g.mass[-1], len(g.mass)))
    key = table_hash(DEFAULT_PARAMS, grid, site.receiver)[:16]
    return Path(cache_dir) / f"vturn_table-{key}.zarr", grid
