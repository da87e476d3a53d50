"""Batch planning jobs: a TOML file of piles × strategies × depths, run as one job graph.

A job file (see ``examples/*.toml``)::

    name = "reference"
    model = "neural"              # or "oracle" (the simulator itself: exact, slow)
    horizon = 15                  # N; an int, or a list to sweep
    weights = [2.0, 1.0, 1.0]
    receiver = [-12.0, -3.0, -30.0]   # x m, y m, heading deg
    region = [-5.0, 8.0, 0.0, 6.0]    # x_min, x_max, y_min, y_max m
    closed_loop = false           # or [false, true]
    save_piles = true             # per-cycle heightfields (Zarr) beside each result

    [[sweep]]                     # one or more; keys here override the defaults above
    piles = [0, 1, {path = "my_pile.npy"},
             {path = "out/plan/piles.zarr", array = "executed", index = 5}]
    strategies = ["nominal", "max-loading", "greedy", "tree"]
    depths = [1, 2, 4]            # tree depths (other strategies look one step ahead)

A pile is a reference seed, a ``.npy`` or Zarr heightfield, or one pile of an
[n, ny, nx] Zarr array (``index``): in a plan's ``piles.zarr``, 0 is the initial
pile and K the pile after K loadings, so a site can replan from where it is.
Everything is validated before any work starts; a bad file is an InputError
naming the key.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from wlplan.engine.loaders import DEFAULT_MODEL, MODELS
from wlplan.engine.piles import PileSource
from wlplan.engine.search import STRATEGIES
from wlplan.engine.settings import DEFAULT_STRATEGY, TREE_DEPTH, SearchSettings
from wlplan.models.errors import InputError
from wlplan.models.scenario import DIG_REGION, HORIZON, RECEIVER_POSE, WEIGHTS, Region

_TOP = {"name", "model", "horizon", "weights", "receiver", "region", "closed_loop", "piles",
        "strategies", "depths", "sweep", "save_piles", "plots"}
_SWEEP = {"piles", "strategies", "depths", "horizon", "weights", "closed_loop", "save_piles"}


@dataclass(frozen=True)
class Job:
    """The settings of ``wlplan run`` and ``wlplan demo``: a validated job file."""

    name: str
    """The job's name (progress bar, ``job.json``); default: the job file's stem."""
    model: str
    """The world model, one of :data:`engine.loaders.MODELS`."""
    searches: tuple[SearchSettings, ...]
    """Every search of the sweeps, each once, in job order."""
    plots: bool = False
    """Three PNGs per search (slow for big sweeps)."""
    source: dict = field(default_factory=dict, repr=False)
    """The job file as read, pile paths made absolute: saved whole beside the results."""


def load_job(path: Path) -> Job:
    path = Path(path)
    if not path.exists():
        raise InputError(f"job file not found: {path}")
    if not path.is_file():
        raise InputError(f"job file {path} is not a file")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    return parse_job(data, base=path.parent, name=path.stem)


def parse_job(data: dict, *, base: Path = Path("."), name: str = "job") -> Job:
    """A Job from parsed TOML; InputError naming the first problem."""
    _unknown(data, _TOP, "job")
    model = data.get("model", DEFAULT_MODEL)
    if model not in MODELS:
        raise InputError(f"job: model must be {' or '.join(map(repr, MODELS))}, got {model!r}")
    sweeps = data.get("sweep", [{}])
    if not isinstance(sweeps, list) or not all(isinstance(s, dict) for s in sweeps):
        raise InputError("job: [[sweep]] must be a list of tables")
    searches: dict[str, SearchSettings] = {}
    for i, sw in enumerate(sweeps):
        _unknown(sw, _SWEEP, f"sweep {i + 1}")
        merged = {k: sw.get(k, data.get(k)) for k in _SWEEP}
        if merged["save_piles"] is None:
            merged["save_piles"] = True
        for spec in _sweep(merged, data, base, f"sweep {i + 1}"):
            other = searches.setdefault(spec.label, spec)  # the same search twice runs once
            if other != spec:
                raise InputError(
                    f"sweep {i + 1}: two different searches would share the results folder "
                    f"{spec.label} (piles {_where(other)} and {_where(spec)}); give the pile "
                    "files different names")
    if not searches:
        raise InputError("job: no searches (empty piles or strategies)")
    name = str(data.get("name", name))
    return Job(name=name, model=model, searches=tuple(searches.values()),
               plots=_bool(data.get("plots", False), "plots"),
               source=_resolved({**data, "name": name}, base))


def job_file_text(job: Job) -> str:
    """The job file that reruns ``job`` from any folder (pile paths absolute), as TOML."""
    tables = job.source.get("sweep", [])
    lines = [f"{k} = {_toml(v)}" for k, v in job.source.items() if k != "sweep"]
    for sw in tables:
        lines += ["", "[[sweep]]", *(f"{k} = {_toml(v)}" for k, v in sw.items())]
    return "\n".join(lines) + "\n"


def _resolved(data: dict, base: Path) -> dict:
    """``data`` with the paths of its pile tables made absolute (they are read relative to
    the job file's folder)."""
    def pile(p):
        if isinstance(p, dict) and isinstance(p.get("path"), str):
            return {**p, "path": str((base / p["path"]).resolve())}
        return p

    def piles(d: dict) -> dict:
        v = d.get("piles")
        if v is None:
            return d
        return {**d, "piles": [pile(p) for p in v] if isinstance(v, list) else pile(v)}

    out = piles(dict(data))
    if isinstance(out.get("sweep"), list):
        out["sweep"] = [piles(sw) for sw in out["sweep"]]
    return out


def _toml(v) -> str:
    """A TOML value: the job file's values are numbers, strings, booleans, lists and
    inline tables (a pile given by path)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML form for {v!r}")


def _sweep(sw: dict, top: dict, base: Path, where: str):
    # A key left out takes its default; one given empty or zero is an error, not a default.
    piles = [_pile(p, base, where) for p in _list(sw["piles"], [PileSource().seed], "piles",
                                                   where)]
    strategies = _list(sw["strategies"], [DEFAULT_STRATEGY], "strategies", where)
    for s in strategies:
        if s not in STRATEGIES:
            raise InputError(f"{where}: unknown strategy {s!r}; choose from "
                             f"{', '.join(STRATEGIES)}")
    depths = [_int(d, "depths", where) for d in _list(sw["depths"], [TREE_DEPTH], "depths",
                                                      where)]
    horizons = [_int(n, "horizon", where) for n in _list(sw["horizon"], [HORIZON], "horizon",
                                                          where)]
    loops = [_bool(v, "closed_loop") for v in _list(sw["closed_loop"], [False], "closed_loop",
                                                     where)]
    weights = _floats(list(WEIGHTS) if sw["weights"] is None else sw["weights"], 3, "weights",
                      where)
    save = _bool(sw["save_piles"], "save_piles")
    receiver = _floats(top.get("receiver", [RECEIVER_POSE[0], RECEIVER_POSE[1],
                                            math.degrees(RECEIVER_POSE[2])]), 3, "receiver", where)
    receiver[2] = (receiver[2] + 180.0) % 360.0 - 180.0  # a heading, as the CLI takes it
    r = top.get("region")
    try:
        region = DIG_REGION if r is None else Region(*_floats(r, 4, "region", where))
    except InputError as exc:
        raise InputError(exc.args[0] if str(exc).startswith(where) else f"{where}: {exc}") \
            from None
    site = dict(receiver=(receiver[0], receiver[1], math.radians(receiver[2])), region=region,
                weights=tuple(weights), save_piles=save)
    for pile in piles:
        for n in horizons:
            for strategy in strategies:
                for d in (depths if strategy == "tree" else [1]):
                    for loop in loops:
                        try:
                            yield SearchSettings(pile=pile, horizon=n, strategy=strategy,
                                                 depth=d, closed_loop=loop, **site)
                        except InputError as exc:  # say where in the job file
                            raise InputError(f"{where}: {exc}") from None


def _where(spec: SearchSettings) -> str:
    p = spec.pile
    return p.path if p.path is not None else f"seed {p.seed}"


def _pile(p, base: Path, where: str) -> PileSource:
    if isinstance(p, bool):
        raise InputError(f"{where}: piles entries are seeds (int) or {{path = ...}}, got {p!r}")
    if isinstance(p, int):
        if p < 0:
            raise InputError(f"{where}: pile seeds must be >= 0, got {p}")
        return PileSource(seed=p)
    if isinstance(p, dict):
        _unknown(p, {"path", "array", "index"}, f"{where} pile")
        if not isinstance(p.get("path"), str):
            raise InputError(f"{where}: a pile table needs path = \"...\"")
        path = Path(p["path"])
        path = path if path.is_absolute() else base / path
        if not path.exists():
            raise InputError(f"{where}: pile file not found: {path}")
        if p.get("array") is not None and not isinstance(p["array"], str):
            raise InputError(f"{where}: a pile's array must be a name (string), "
                             f"got {p['array']!r}")
        if p.get("array") is not None and path.suffix == ".npy":
            raise InputError(f"{where}: {path} is a .npy file, which holds one array: "
                             "leave out array (it names an array inside a Zarr store)")
        index = p.get("index")
        if index is not None and (isinstance(index, bool) or not isinstance(index, int)):
            raise InputError(f"{where}: a pile's index must be a whole number (the pile K of "
                             f"a [n, ny, nx] array), got {index!r}")
        return PileSource(seed=None, path=str(path), array=p.get("array"), index=index)
    raise InputError(f"{where}: piles entries are seeds (int) or {{path = ...}}, got {p!r}")


def _unknown(d: dict, allowed: set, where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise InputError(f"{where}: unknown key(s) {', '.join(extra)}; allowed: "
                         f"{', '.join(sorted(allowed))}")


def _list(v, default: list, key: str, where: str) -> list:
    """``v`` as a list (a scalar is a list of one); ``default`` where the key is absent."""
    if v is None:
        return list(default)
    if isinstance(v, list) and not v:
        raise InputError(f"{where}: {key} is empty; leave the key out for the default "
                         f"{default if len(default) != 1 else default[0]!r}")
    return list(v) if isinstance(v, list) else [v]


def _int(v, key: str, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{where}: {key} must be integers, got {v!r}")
    return v


def _bool(v, key: str) -> bool:
    if not isinstance(v, bool):
        raise InputError(f"job: {key} must be true or false, got {v!r}")
    return v


def _floats(v, n: int, key: str, where: str) -> list[float]:
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
        raise InputError(f"{where}: {key} must be a list of {n} numbers, got {v!r}")
    out = [float(x) for x in v]
    if not all(math.isfinite(x) for x in out):
        raise InputError(f"{where}: {key} must be finite, got {v!r}")
    return out
