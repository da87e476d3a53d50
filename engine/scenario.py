"""A planning scenario as data: pile, receiver, dig region, horizon, weights (SPEC §2, §5)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from wlplan.engine.search import Settings
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield, check_pose
from wlplan.models.listup import EDGE_HEIGHT
from wlplan.models.scenario import (
    DIG_REGION,
    HORIZON,
    NORMALISATION,
    RECEIVER_POSE,
    WEIGHTS,
    Normalisation,
    Region,
)


@dataclass(frozen=True)
class PileSource:
    """Where the initial pile comes from: a reference seed, a ``.npy`` file or a Zarr array."""

    seed: int | None = 0  # reference pile seed (0–9: the ten piles); None = nominal pile
    path: str | None = None  # .npy file or Zarr store; overrides ``seed``
    array: str | None = None  # array inside a Zarr store (default: the store's root array)
    # pile K of a [n, ny, nx] Zarr array, such as a plan's piles.zarr (K = 0: before the
    # first loading, K: after K loadings; negative counts from the end, as in Python)
    index: int | None = None

    def label(self) -> str:
        if self.path is None:
            return "nominal" if self.seed is None else f"seed-{self.seed}"
        return (Path(self.path).stem + (f"-{self.array}" if self.array else "")
                + (f"-{self.index}" if self.index is not None else ""))

    def load(self) -> Heightfield:
        """The heightfield; InputError naming the problem for a bad file."""
        from wlplan.models.pile import reference_pile

        if self.path is None:
            return reference_pile(self.seed)
        p = Path(self.path)
        if not p.exists():
            raise InputError(f"pile file not found: {p}")
        ref = reference_pile(None, relax_to_repose=False)
        origin = ref.origin
        if p.suffix == ".npy" and self.index is not None:
            raise InputError(f"{p}: a pile index picks one pile of a Zarr array of piles; "
                             "a .npy file holds one pile (leave the index out)")
        if p.suffix == ".npy":
            try:
                z = np.load(p, allow_pickle=False)
            except (ValueError, OSError):
                # numpy's own message suggests allow_pickle, which is not the cure here
                raise InputError(f"cannot read {p} as a .npy array of heights (not a NumPy "
                                 ".npy file of numbers)") from None
        else:
            z, origin = _zarr_heights(p, self.array, origin, self.index)
        if p.suffix == ".npy" and z.shape != ref.shape:
            raise InputError(
                f"{p}: heightfield shape {z.shape} does not match the reference map {ref.shape}"
                " (a .npy file carries no origin; use a Zarr array with an 'origin' attribute)"
            )
        try:
            return Heightfield(z, origin, ref.cell)
        except InputError as exc:  # a job reads many piles: say which one is bad
            where = (f"{p}" + (f" array {self.array!r}" if self.array else "")
                     + (f" pile {self.index}" if self.index is not None else ""))
            raise InputError(f"{where}: {exc}") from None


def _zarr_heights(path: Path, array: str | None, origin, index: int | None = None):
    """Heights [ny, nx] m and origin (x m, y m) of a Zarr array, or of its pile ``index``
    where it holds [n, ny, nx] piles; InputError naming the store."""
    import zarr

    try:
        node = zarr.open(str(path), mode="r")
        group = not isinstance(node, zarr.Array)
        names = ", ".join(sorted(node.array_keys())) if group else ""
    except (KeyError, ValueError, OSError, TypeError) as exc:
        raise InputError(f"cannot read a heightfield from Zarr store {path}: {exc}") from None
    if group and array is None:
        raise InputError(f"{path} is a Zarr group: name its heightfield array (`wlplan plan "
                         f"--array NAME`, or array = \"NAME\" in a job); arrays in it: "
                         f"{names or 'none'}")
    if array is not None and not group:
        raise InputError(f"{path} is a single Zarr array, not a group: it has no array "
                         f"{array!r} (leave the array name out)")
    try:
        arr = node if array is None else node.get(array)
    except (KeyError, ValueError, OSError, TypeError) as exc:
        raise InputError(f"cannot read a heightfield from Zarr store {path}: {exc}") from None
    if not isinstance(arr, zarr.Array):
        raise InputError(f"{path} has no array {array!r}; arrays in it: {names or 'none'}")
    where = f"{path}" + (f" array {array!r}" if array else "")
    if arr.ndim not in (2, 3):
        raise InputError(f"{where} has shape {list(arr.shape)}: neither one pile [ny, nx] nor "
                         "a stack of piles [n, ny, nx]")
    if arr.ndim == 3 and index is None:
        raise InputError(f"{where} holds {arr.shape[0]} piles {list(arr.shape)} (a plan's "
                         "piles.zarr: before the first loading, then after each one); pick "
                         "one with --index K (index = K in a job; 0 = the initial pile)")
    if arr.ndim == 2 and index is not None:
        raise InputError(f"{where} holds one pile {list(arr.shape)}: an index applies to "
                         "[n, ny, nx] arrays of piles only (leave it out)")
    if index is not None and not -arr.shape[0] <= index < arr.shape[0]:
        raise InputError(f"{where} holds piles 0 to {arr.shape[0] - 1}; index {index} is "
                         "not one of them")
    # A chunk that is not there reads as the fill value: that is Zarr's own encoding of
    # an all-fill chunk (zarr 3 skips writing those by default), so flat ground at 0 m
    # may have no chunk file, and a store cannot tell that from a lost one.
    try:
        z = np.asarray(arr[...] if index is None else arr[index])
        origin = arr.attrs.get("origin", origin)
    except Exception as exc:  # noqa: BLE001 - codecs raise anything (zstd: RuntimeError)
        raise InputError(f"cannot read a heightfield from Zarr store {path}: damaged data "
                         f"({type(exc).__name__}: {exc})") from None
    if (not isinstance(origin, list | tuple) or len(origin) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)):
        raise InputError(f"{path}: the 'origin' attribute must be two numbers (x m, y m), "
                         f"got {origin!r}")
    return z, tuple(origin)


# Only the ratios of the weights matter (scaling all three scales every cost alike), so
# a bound loses nothing; it keeps the costs (a few units per cycle per unit weight, 86
# at most for an empty bucket) far from float overflow: at 1e308 every cost was inf
# and the chosen candidate arbitrary.
MAX_WEIGHT = 1e6


def _compact(values) -> str:
    """A tuple of numbers printed short (1e308 as 1e+308, not 309 digits)."""
    try:
        return "(" + ", ".join(f"{float(v):.4g}" for v in values) + ")"
    except (TypeError, ValueError):
        return repr(values)


@dataclass(frozen=True)
class Scenario:
    """Everything a plan depends on besides the strategy (SPEC §2 defaults)."""

    pile: PileSource = field(default_factory=PileSource)
    receiver: tuple[float, float, float] = RECEIVER_POSE  # dump pose (x m, y m, θ rad)
    region: Region = DIG_REGION
    horizon: int = HORIZON  # N loading cycles
    weights: tuple[float, float, float] = WEIGHTS
    norm: Normalisation = NORMALISATION

    def __post_init__(self) -> None:
        w = tuple(float(v) for v in self.weights)
        if (len(w) != 3 or not all(math.isfinite(v) and 0 <= v <= MAX_WEIGHT for v in w)
                or not any(w)):
            raise InputError(f"weights must be 3 numbers in [0, {MAX_WEIGHT:g}], not all 0, "
                             f"got {_compact(self.weights)}")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "receiver", tuple(float(v) for v in self.receiver))

    def settings(self) -> Settings:
        return Settings(self.weights, self.norm, self.region)

    def check(self, hf: Heightfield) -> None:
        """Validate against the loaded pile: receiver on the map and clear of soil."""
        check_pose(hf, self.receiver, what="receiver pose")
        ix = int(round((self.receiver[0] - hf.origin[0]) / hf.cell))
        iy = int(round((self.receiver[1] - hf.origin[1]) / hf.cell))
        if hf.z[max(iy - 10, 0) : iy + 11, max(ix - 10, 0) : ix + 11].max() > EDGE_HEIGHT:
            raise InputError(
                f"receiver pose ({self.receiver[0]:.1f}, {self.receiver[1]:.1f}) is inside the "
                "pile: a truck needs flat ground within 1 m"
            )
        x0, x1, y0, y1 = hf.extent
        r = self.region
        if r.x_max < x0 or r.x_min > x1 or r.y_max < y0 or r.y_min > y1:
            raise InputError("the dig region does not overlap the map")

    def as_dict(self) -> dict:
        d = asdict(self)
        if d["pile"]["index"] is None:  # absent, as before it existed: search keys unchanged
            del d["pile"]["index"]
        d["receiver"] = {"x_m": self.receiver[0], "y_m": self.receiver[1],
                         "theta_deg": math.degrees(self.receiver[2])}
        return d


def vturn_table_for(scenario: Scenario, cache_dir: Path, *, progress: bool = True):
    """The V-turn table for this receiver and region: the shipped one, or one built once.

    A scenario other than the reference one gets its own table under ``cache_dir``
    (keyed by its parameter hash), so the shipped table is never overwritten.
    """
    from wlplan.models.vturn_table import VTurnTable

    own = _own_table(scenario, cache_dir)
    if own is None:
        return VTurnTable.open_or_build(progress=progress)
    path, grid = own
    return VTurnTable.open_or_build(path, grid=grid, dump_pose=scenario.receiver,
                                    progress=progress)


def vturn_table_path(scenario: Scenario, cache_dir: Path) -> Path | None:
    """Where ``vturn_table_for`` keeps this scenario's own table; None: the shipped one."""
    own = _own_table(scenario, cache_dir)
    return None if own is None else own[0]


def _own_table(scenario: Scenario, cache_dir: Path):
    """(path, grid) of the table this scenario needs under ``cache_dir``, or None."""
    from wlplan.models.vturn import DEFAULT_PARAMS
    from wlplan.models.vturn_table import DEFAULT_GRID, TableGrid, table_hash

    if scenario.receiver == tuple(RECEIVER_POSE) and scenario.region == DIG_REGION:
        return None
    r, g = scenario.region, DEFAULT_GRID
    step = (g.x[1] - g.x[0], g.y[1] - g.y[0])
    nx = max(2, int(math.ceil((r.x_max - r.x_min) / step[0])) + 1)
    ny = max(2, int(math.ceil((r.y_max - r.y_min) / step[1])) + 1)
    th = (math.degrees(g.theta[0]), math.degrees(g.theta[-1]), len(g.theta))
    grid = TableGrid.regular(x=(r.x_min, r.x_max, nx), y=(r.y_min, r.y_max, ny), theta_deg=th,
                             mass=(g.mass[0], g.mass[-1], len(g.mass)))
    key = table_hash(DEFAULT_PARAMS, grid, scenario.receiver)[:16]
    return Path(cache_dir) / f"vturn_table-{key}.zarr", grid
