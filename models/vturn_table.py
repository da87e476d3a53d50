"""The V-turn look-up table (paper §4.2, last paragraph; SPEC §3).

The search needs V-turn time and work for thousands of dig candidates per
plan, and the direct model (:func:`models.vturn.vturn_cost`) runs an
optimisation per pose. So V-turn-1 and V-turn-2 are precomputed over a grid of
dig poses (x, y, θ) and interpolated at search time.

The optimal V-turn is the best of several *branches* (local optima of the
paper's objective, one per sector of switch-back headings), and where two
branches tie the optimal time jumps. Interpolating the optimal time across such
a jump is wrong by the size of the jump, so the table keeps every competitive
branch per node: its objective and its two leg lengths. A look-up interpolates
each branch's objective multilinearly, takes the branch with the lowest one,
interpolates that branch's leg lengths and turns them into time and work with
one-dimensional leg tables (time and work of a rest-to-rest leg against its
length, per load mass), as the direct model does at the switch of winner.

The table is a Zarr v3 store. Its attributes hold a SHA-256 hash of every
parameter it was built from (all of :class:`models.vturn.VTurnParams`, which
includes the machine constants, the dump pose, the grid axes and a format
version); :meth:`VTurnTable.open` refuses a store whose hash differs and
:meth:`VTurnTable.open_or_build` rebuilds it. The product ships the table built
for the defaults at ``models/data/vturn_table.zarr``.
"""

from __future__ import annotations

import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from wlplan.models.atomic import atomic_path
from wlplan.models.digest import spec_digest
from wlplan.models.errors import InputError
from wlplan.models.scenario import DIG_REGION, RECEIVER_POSE
from wlplan.models.vturn import (
    DEFAULT_PARAMS,
    VTurnParams,
    leg_time_work,
    path_time_work,
    vturn_paths_branches,
)

TABLE_FORMAT = "vturn-table-2"  # bump when the store layout or the look-up changes
BRANCH_PRUNE = 2.0  # a branch is stored where its objective is <= this × the node's best
LEG_STEP = 0.01  # m, spacing of the leg tables
_WEIGHT_EPS = 1e-9  # a corner with less interpolation weight does not veto a branch
DEFAULT_PATH = Path(__file__).parent / "data" / "vturn_table.zarr"


class StaleTableError(InputError):
    """A stored table was built from other parameters (or is damaged)."""


@dataclass(frozen=True)
class TableGrid:
    """Axes of the table; every axis strictly increasing, at least two points."""

    x: tuple[float, ...]  # m, dig point x
    y: tuple[float, ...]  # m, dig point y
    theta: tuple[float, ...]  # rad, dig heading, inside (-π, π]
    mass: tuple[float, ...]  # kg, load carried on V-turn-2, starting at 0

    def __post_init__(self) -> None:
        for name in ("x", "y", "theta", "mass"):
            axis = tuple(float(v) for v in getattr(self, name))
            if len(axis) < 2 or not all(math.isfinite(v) for v in axis):
                raise InputError(f"table axis {name} needs >= 2 finite values, got {axis}")
            if any(b <= a for a, b in zip(axis, axis[1:], strict=False)):
                raise InputError(f"table axis {name} must increase strictly, got {axis}")
            object.__setattr__(self, name, axis)
        if not (-math.pi < self.theta[0] and self.theta[-1] <= math.pi):
            raise InputError("table heading axis must lie inside (-pi, pi]")
        if self.mass[0] != 0.0:
            raise InputError("table mass axis must start at 0 kg (V-turn-2 with an empty bucket)")

    @classmethod
    def regular(cls, *, x=(DIG_REGION.x_min, DIG_REGION.x_max, 14),
                y=(DIG_REGION.y_min, DIG_REGION.y_max, 7), theta_deg=(20.0, 160.0, 29),
                mass=(0.0, 8000.0, 5)) -> TableGrid:
        """Evenly spaced axes from (first, last, count) triples; headings in degrees."""
        def axis(lo, hi, n):
            return tuple(np.linspace(lo, hi, int(n)).tolist())

        th = axis(*theta_deg)
        return cls(axis(*x), axis(*y), tuple(math.radians(v) for v in th), axis(*mass))

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return len(self.x), len(self.y), len(self.theta), len(self.mass)

    def poses(self) -> np.ndarray:
        """[nx*ny*nθ, 3] every grid pose (x m, y m, θ rad), C order over (x, y, θ)."""
        g = np.meshgrid(self.x, self.y, self.theta, indexing="ij")
        return np.stack(g, axis=-1).reshape(-1, 3)

    def as_dict(self) -> dict:
        return {k: list(getattr(self, k)) for k in ("x", "y", "theta", "mass")}


# The shipped grid: the SPEC's dig region at 1 m, headings 20°..160° at 5°
# (listup headings are ~90° on a straight face and stay within ±70° of it at
# pile corners), loads 0..8 t at 2 t (a heaped 3 m³ bucket holds ~5.5 t).
# 5° rather than 10°: the branches' objectives curve strongly with heading, and
# a 10° grid picked the wrong branch about twice as often (docs/vturn.md).
DEFAULT_GRID = TableGrid.regular()


class VTurnLookup(NamedTuple):
    """Batched V-turn costs, one entry per queried pose."""

    t1: np.ndarray  # [B] s, V-turn-1 time
    w1: np.ndarray  # [B] J, V-turn-1 work
    t2: np.ndarray  # [B] s, V-turn-2 time
    w2: np.ndarray  # [B] J, V-turn-2 work


def table_hash(params: VTurnParams, grid: TableGrid, dump_pose) -> str:
    """SHA-256 over every input of the table: model parameters, grid, dump pose, format."""
    spec = {
        "format": TABLE_FORMAT,
        "branch_prune": BRANCH_PRUNE,
        "leg_step": LEG_STEP,
        "params": params.as_dict(),
        "grid": grid.as_dict(),
        "dump_pose": [float(v) for v in dump_pose],
    }
    return spec_digest(spec)  # floats print as exact reprs


@dataclass(frozen=True)
class VTurnTable:
    """V-turn branches, times and works on a grid; :meth:`lookup` interpolates a batch."""

    grid: TableGrid
    t1: np.ndarray  # [nx, ny, nθ] s, direct model (best branch) at the node
    w1: np.ndarray  # [nx, ny, nθ] J
    t2: np.ndarray  # [nx, ny, nθ, nm] s
    w2: np.ndarray  # [nx, ny, nθ, nm] J
    switch: np.ndarray  # [nx, ny, nθ, 2, 3] best switch-back poses of V-turn-1 and V-turn-2
    lengths: np.ndarray  # [nx, ny, nθ, 4] m, best reverse/forward leg lengths of V1 then V2
    branch_objective: np.ndarray  # [nx, ny, nθ, 2, K] float32, per V-turn and sector; NaN: none
    branch_legs: np.ndarray  # [nx, ny, nθ, 2, K, 2] float32 m, reverse/forward leg lengths
    leg_time: np.ndarray  # [nm + 1, nL] s: leg of length LEG_STEP·(i+1) at each load; last row
    leg_work: np.ndarray  # [nm + 1, nL] J:   empty with the approach target (V-turn-1 forward)
    param_hash: str
    attrs: dict = field(default_factory=dict, repr=False)  # build metadata (date, seconds)

    # --- search-time interface ----------------------------------------------------------

    def lookup(self, poses, mass) -> VTurnLookup:
        """Interpolated costs for dig poses [B, 3] (x m, y m, θ rad) and loads mass [B] kg.

        mass may be a scalar. Raises InputError for a pose outside the grid, a
        non-finite value or a mass outside [0, top of the mass axis]: the table
        never extrapolates.
        """
        poses, mass = self._check(poses, mass)
        g = self.grid
        cells = [_cell(np.asarray(a), v) for a, v in zip((g.x, g.y, g.theta), poses.T,
                                                          strict=True)]
        m_cell = _cell(np.asarray(g.mass), mass)
        nodes, weights = _corners(cells, g.shape[:3])
        legs1, legs2 = (self._branch_legs(v, nodes, weights) for v in (0, 1))
        zero = np.zeros(len(mass))
        t1r, w1r = self._leg(legs1[:, 0], (zero.astype(int), zero))  # empty
        t1f, w1f = self._leg(legs1[:, 1], (np.full(len(mass), len(g.mass)), zero))  # approach
        t2r, w2r = self._leg(legs2[:, 0], m_cell)
        t2f, w2f = self._leg(legs2[:, 1], m_cell)
        out = VTurnLookup(t1=t1r + t1f, w1=w1r + w1f, t2=t2r + t2f, w2=w2r + w2f)
        # no branch is stored at every weighted corner (rare): interpolate the node optima
        for k, (name, lost) in enumerate((("t1", legs1), ("w1", legs1), ("t2", legs2),
                                          ("w2", legs2))):
            miss = np.isnan(lost[:, 0])
            if miss.any():
                sub = [(i[miss], f[miss]) for i, f in (*cells, m_cell)]
                values = getattr(self, name)
                out[k][miss] = _multilinear(values, sub[:values.ndim])
        return out

    def _branch_legs(self, v: int, nodes: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """[B, 2] m: interpolated legs of V-turn v's branch with the lowest interpolated objective.

        A branch counts only where every corner with a weight stores it (at a node:
        that node); NaN rows where none does.
        """
        k_all = self.branch_objective.shape[-1]
        obj = self.branch_objective.reshape(-1, 2, k_all)[nodes, v]  # [B, 8, K]
        counts = weights[..., None] > _WEIGHT_EPS
        obj = np.where(counts, obj, 0.0)
        interp = np.einsum("bc,bck->bk", weights, obj)
        missing = np.isnan(interp)
        best = np.argmin(np.where(missing, np.inf, interp), axis=1)
        legs = self.branch_legs.reshape(-1, 2, k_all, 2)[nodes, v, best[:, None]]  # [B, 8, 2]
        out = np.einsum("bc,bcl->bl", weights, np.where(counts, legs, 0.0))
        out[missing.all(axis=1)] = np.nan
        return out

    def _leg(self, length: np.ndarray, m_cell) -> tuple[np.ndarray, np.ndarray]:
        """(time s [B], work J [B]) of legs of length [B] m, linear in length and in load.

        m_cell: (row [B], fraction [B]) between leg-table rows row and row + 1.
        """
        row, frac = m_cell
        n_len = self.leg_time.shape[1]
        pos = np.clip(np.nan_to_num(length) / LEG_STEP - 1.0, 0.0, n_len - 1.0)
        i = np.minimum(pos.astype(int), n_len - 2)
        u = pos - i
        up = np.minimum(row + 1, len(self.leg_time) - 1)
        out = []
        for table in (self.leg_time, self.leg_work):
            lo = table[row, i] * (1 - u) + table[row, i + 1] * u
            hi = table[up, i] * (1 - u) + table[up, i + 1] * u
            out.append(lo * (1 - frac) + hi * frac)
        return out[0], out[1]

    def _check(self, poses, mass) -> tuple[np.ndarray, np.ndarray]:
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise InputError(f"poses must have shape [B, 3] (x, y, theta), got {poses.shape}")
        mass = np.broadcast_to(np.asarray(mass, dtype=float), poses.shape[:1])
        _check_finite(poses, "dig pose")
        _check_finite(mass, "load mass")
        if (mass < 0).any():
            i = int(np.argmax(mass < 0))
            raise InputError(f"load mass must be >= 0 kg, got {mass[i]} at index {i}")
        theta = poses[:, 2]
        wrap = (theta <= -math.pi) | (theta > math.pi)  # leave in-range headings bit-exact
        theta = np.where(wrap, np.remainder(theta + math.pi, 2 * math.pi) - math.pi, theta)
        poses = np.column_stack([poses[:, :2], theta])
        g = self.grid
        for col, (name, axis, unit, scale) in enumerate([
            ("x", g.x, "m", 1.0), ("y", g.y, "m", 1.0), ("theta", g.theta, "deg", 180 / math.pi)
        ]):
            _check_range(poses[:, col], axis, f"dig pose {name}", unit, scale)
        _check_range(mass, g.mass, "load mass", "kg", 1.0)
        return poses, mass

    # --- storage ----------------------------------------------------------------------------

    @classmethod
    def open(cls, path=DEFAULT_PATH, *, params: VTurnParams = DEFAULT_PARAMS,
             grid: TableGrid = DEFAULT_GRID, dump_pose=RECEIVER_POSE) -> VTurnTable:
        """Load a stored table, refusing it (StaleTableError) unless its hash matches."""
        import zarr

        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(2, "no V-turn table", str(path))
        want = table_hash(params, grid, dump_pose)
        try:
            root = zarr.open_group(str(path), mode="r")
            got = root.attrs.get("param_hash")
            if got != want:
                raise StaleTableError(
                    f"V-turn table {path} was built from other parameters "
                    f"(hash {str(got)[:12]}, expected {want[:12]})"
                )
            arrays = {k: np.asarray(root[k][...]) for k in _ARRAYS}
        except StaleTableError:
            raise
        except Exception as exc:  # damaged or foreign store: same answer as stale
            raise StaleTableError(f"V-turn table {path} cannot be read: {exc}") from exc
        table = cls(grid=grid, param_hash=want, attrs=dict(root.attrs), **arrays)
        _check_shapes(table, path)
        return table

    @classmethod
    def open_or_build(cls, path=None, *, params: VTurnParams = DEFAULT_PARAMS,
                      grid: TableGrid = DEFAULT_GRID, dump_pose=RECEIVER_POSE,
                      workers: int | None = None, progress: bool = True) -> VTurnTable:
        """The table for these parameters: the stored one if current, else rebuilt and saved.

        path defaults to the shipped models/data/vturn_table.zarr.
        """
        path = Path(path) if path is not None else DEFAULT_PATH
        try:
            return cls.open(path, params=params, grid=grid, dump_pose=dump_pose)
        except (FileNotFoundError, StaleTableError) as exc:
            if progress:
                print(f"V-turn table: rebuilding ({exc})", file=sys.stderr)
        table = build_table(params=params, grid=grid, dump_pose=dump_pose, workers=workers,
                            progress=progress)
        table.save(path, dump_pose=dump_pose, params=params)
        return table

    def save(self, path, *, dump_pose=RECEIVER_POSE, params: VTurnParams = DEFAULT_PARAMS):
        """Write the store atomically: build in a sibling temp dir, then rename into place."""
        import zarr

        with atomic_path(Path(path), folder=True) as tmp:
            root = zarr.open_group(str(tmp), mode="w")
            for name in _ARRAYS:
                data = getattr(self, name)
                root.create_array(name, shape=data.shape, dtype=data.dtype)[...] = data
            for name in ("x", "y", "theta", "mass"):  # axes, for readers without this code
                axis = np.asarray(getattr(self.grid, name))
                root.create_array(f"axis_{name}", shape=axis.shape, dtype=axis.dtype)[...] = axis
            # the hash goes in last, so a half-written store never looks current
            root.attrs.update({**self.attrs, "params": params.as_dict(),
                               "grid": self.grid.as_dict(), "dump_pose": list(dump_pose),
                               "format": TABLE_FORMAT})
            root.attrs["param_hash"] = self.param_hash


_ARRAYS = ("t1", "w1", "t2", "w2", "switch", "lengths", "branch_objective", "branch_legs",
           "leg_time", "leg_work")


def _check_shapes(table: VTurnTable, path) -> None:
    nx, ny, nt, nm = table.grid.shape
    k = table.branch_objective.shape[-1] if table.branch_objective.ndim == 5 else 0
    n_len = table.leg_time.shape[-1] if table.leg_time.ndim == 2 else 0
    want = {"t1": (nx, ny, nt), "w1": (nx, ny, nt), "t2": (nx, ny, nt, nm),
            "w2": (nx, ny, nt, nm), "switch": (nx, ny, nt, 2, 3), "lengths": (nx, ny, nt, 4),
            "branch_objective": (nx, ny, nt, 2, k), "branch_legs": (nx, ny, nt, 2, k, 2),
            "leg_time": (nm + 1, n_len), "leg_work": (nm + 1, n_len)}
    for name, shape in want.items():
        arr = getattr(table, name)
        # NaN marks a branch that is not stored; every node stores its best one
        ok = (~np.isinf(arr)).all() if name.startswith("branch_") else np.isfinite(arr).all()
        if arr.shape != shape or k < 1 or n_len < 2 or not ok:
            raise StaleTableError(f"V-turn table {path}: array {name} is damaged")
    if not np.isfinite(table.branch_objective).any(axis=-1).all():
        raise StaleTableError(f"V-turn table {path}: array branch_objective is damaged")


# --- build ------------------------------------------------------------------------------


def _solve_node(task) -> tuple:
    """Direct model at one grid pose, every branch: the node's arrays (see _ARRAYS)."""
    pose, masses, dump_pose, params = task
    b1, b2 = vturn_paths_branches(pose, dump_pose, p=params)
    v1, v2 = (min(b, key=lambda path: path.objective) for b in (b1, b2))
    t1, w1 = path_time_work(v1, 0.0, approach_end=True, p=params)
    tw2 = np.array([path_time_work(v2, m, approach_end=False, p=params) for m in masses])
    obj = np.array([[path.objective for path in b] for b in (b1, b2)])  # [2, K]
    legs = np.array([[path.lengths for path in b] for b in (b1, b2)])  # [2, K, 2]
    weak = ~(obj <= BRANCH_PRUNE * obj.min(axis=1, keepdims=True))  # also catches NaN
    obj[weak], legs[weak] = np.nan, np.nan
    return (t1, w1, tw2[:, 0], tw2[:, 1], np.stack([v1.switch, v2.switch]),
            np.concatenate([v1.lengths, v2.lengths]), obj.astype(np.float32),
            legs.astype(np.float32))


def _leg_tables(max_length: float, masses, params: VTurnParams) -> tuple[np.ndarray, ...]:
    """(time [nm + 1, nL] s, work J): legs LEG_STEP..max_length per load; last row: approach."""
    lengths = LEG_STEP * np.arange(1, math.ceil(max_length / LEG_STEP) + 2)
    rows = [(m, False) for m in masses] + [(0.0, True)]
    tw = np.array([[leg_time_work(x, m, approach=a, p=params) for x in lengths]
                   for m, a in rows])
    return tw[..., 0], tw[..., 1]


def build_table(*, params: VTurnParams = DEFAULT_PARAMS, grid: TableGrid = DEFAULT_GRID,
                dump_pose=RECEIVER_POSE, workers: int | None = None,
                progress: bool = True) -> VTurnTable:
    """Run the direct model at every grid pose, in parallel over all cores (or workers)."""
    from tqdm import tqdm

    workers = workers or len(os.sched_getaffinity(0))
    poses = grid.poses()
    tasks = [(pose, grid.mass, tuple(dump_pose), params) for pose in poses]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as ex:
        rows = list(tqdm(ex.map(_solve_node, tasks, chunksize=8), total=len(tasks),
                         desc="V-turn table", unit="pose", disable=not progress,
                         file=sys.stderr))
    nx, ny, nt, nm = grid.shape
    cols = [np.array([r[k] for r in rows]) for k in range(8)]
    arrays = {name: c.reshape((nx, ny, nt, *c.shape[1:]))
              for name, c in zip(_ARRAYS, cols, strict=False)}
    arrays["leg_time"], arrays["leg_work"] = _leg_tables(
        float(np.nanmax(arrays["branch_legs"])) + 1.0, grid.mass, params)
    attrs = {"built": time.strftime("%Y-%m-%d %H:%M:%S %z"),
             "build_seconds": round(time.perf_counter() - t0, 1), "build_workers": workers}
    return VTurnTable(grid=grid, param_hash=table_hash(params, grid, dump_pose), attrs=attrs,
                      **arrays)


# --- interpolation -----------------------------------------------------------------------


def _cell(axis: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower cell index [B] and fraction [B] in [0, 1] of values v on a sorted axis."""
    i = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, len(axis) - 2)
    return i, (v - axis[i]) / (axis[i + 1] - axis[i])


def _corners(cells, shape) -> tuple[np.ndarray, np.ndarray]:
    """Flat node indices [B, 8] and multilinear weights [B, 8] of the cells' corners.

    cells: per axis (lower index [B], fraction [B]) on a grid of this shape (C order).
    """
    strides = np.cumprod((1, *shape[:0:-1]))[::-1]
    nodes = np.zeros((len(cells[0][0]), 8), dtype=np.int64)
    weights = np.ones(nodes.shape)
    for corner in range(8):
        for d, (i, f) in enumerate(cells):
            up = (corner >> d) & 1
            nodes[:, corner] += (i + up) * strides[d]
            weights[:, corner] *= f if up else 1.0 - f
    return nodes, weights


def _multilinear(values: np.ndarray, cells) -> np.ndarray:
    """[B] multilinear interpolation of values [n0, n1, ...] at per-axis (index, fraction)."""
    values = np.ascontiguousarray(values)
    strides = np.array(values.strides) // values.itemsize
    flat = values.ravel()
    base = sum(i * s for (i, _), s in zip(cells, strides, strict=False))
    out = np.zeros(len(base))
    for corner in range(1 << len(cells)):
        w, off = 1.0, 0
        for d, (_, f) in enumerate(cells):
            up = (corner >> d) & 1
            w = w * (f if up else 1.0 - f)
            off += up * strides[d]
        out += w * flat[base + off]
    return out


def _check_finite(arr: np.ndarray, what: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise InputError(f"{what} must be finite, got a non-finite value at index {i}")


def _check_range(v: np.ndarray, axis, what: str, unit: str, scale: float) -> None:
    lo, hi = axis[0], axis[-1]
    tol = 1e-9 * max(1.0, abs(lo), abs(hi))  # round-off at the edges is not extrapolation
    bad = (v < lo - tol) | (v > hi + tol)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"{what} {v[i] * scale:.4g} {unit} (index {i}) is outside the V-turn table's "
            f"range [{lo * scale:.4g}, {hi * scale:.4g}] {unit}; the table does not extrapolate"
        )
