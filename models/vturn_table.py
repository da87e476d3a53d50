"""The V-turn look-up table (paper §4.2, last paragraph; SPEC §3).

The search needs V-turn time and work for thousands of dig candidates per
plan, and the direct model (:func:`models.vturn.vturn_cost`) runs an
optimisation per pose. So V-turn-1 and V-turn-2 are precomputed over a grid of
dig poses (x, y, θ) and, for V-turn-2, load mass, and interpolated
multilinearly at search time.

The table is a Zarr v3 store. Its attributes hold a SHA-256 hash of every
parameter it was built from (all of :class:`models.vturn.VTurnParams`, which
includes the machine constants, the dump pose, the grid axes and a format
version); :meth:`VTurnTable.open` refuses a store whose hash differs and
:meth:`VTurnTable.open_or_build` rebuilds it. The product ships the table built
for the defaults at ``models/data/vturn_table.zarr``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from models.errors import InputError
from models.scenario import DIG_REGION, RECEIVER_POSE
from models.vturn import DEFAULT_PARAMS, VTurnParams, path_time_work, vturn_paths

TABLE_FORMAT = "vturn-table-1"  # bump when the store layout changes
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
                y=(DIG_REGION.y_min, DIG_REGION.y_max, 7), theta_deg=(20.0, 160.0, 15),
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


# The shipped grid: the SPEC's dig region at 1 m, headings 20°..160° at 10°
# (listup headings are ~90° on a straight face and stay within ±70° of it at
# pile corners), loads 0..8 t at 2 t (a heaped 3 m³ bucket holds ~5.5 t).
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
        "params": params.as_dict(),
        "grid": grid.as_dict(),
        "dump_pose": [float(v) for v in dump_pose],
    }
    text = json.dumps(spec, sort_keys=True, allow_nan=False)  # floats print as exact reprs
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class VTurnTable:
    """V-turn times and works on a grid; :meth:`lookup` interpolates a batch."""

    grid: TableGrid
    t1: np.ndarray  # [nx, ny, nθ] s
    w1: np.ndarray  # [nx, ny, nθ] J
    t2: np.ndarray  # [nx, ny, nθ, nm] s
    w2: np.ndarray  # [nx, ny, nθ, nm] J
    switch: np.ndarray  # [nx, ny, nθ, 2, 3] switch-back poses of V-turn-1 and V-turn-2
    lengths: np.ndarray  # [nx, ny, nθ, 4] m, reverse/forward leg lengths of V1 then V2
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
        ax = [np.asarray(a) for a in (self.grid.x, self.grid.y, self.grid.theta, self.grid.mass)]
        cells = [_cell(a, v) for a, v in zip(ax, (*poses.T, mass), strict=True)]
        return VTurnLookup(
            t1=_multilinear(self.t1, cells[:3]),
            w1=_multilinear(self.w1, cells[:3]),
            t2=_multilinear(self.t2, cells),
            w2=_multilinear(self.w2, cells),
        )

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
        theta = np.remainder(poses[:, 2] + math.pi, 2 * math.pi) - math.pi  # to [-π, π)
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

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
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
        _replace_dir(tmp, path)


_ARRAYS = ("t1", "w1", "t2", "w2", "switch", "lengths")


def _replace_dir(tmp: Path, path: Path) -> None:
    """Move tmp to path; a directory cannot be renamed over a non-empty one, so swap."""
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    if path.exists():
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def _check_shapes(table: VTurnTable, path) -> None:
    nx, ny, nt, nm = table.grid.shape
    want = {"t1": (nx, ny, nt), "w1": (nx, ny, nt), "t2": (nx, ny, nt, nm),
            "w2": (nx, ny, nt, nm), "switch": (nx, ny, nt, 2, 3), "lengths": (nx, ny, nt, 4)}
    for name, shape in want.items():
        arr = getattr(table, name)
        if arr.shape != shape or not np.isfinite(arr).all():
            raise StaleTableError(f"V-turn table {path}: array {name} is damaged")


# --- build ------------------------------------------------------------------------------


def _solve_node(task) -> tuple:
    """Direct model at one grid pose: (t1, w1, t2 [nm], w2 [nm], switch [2, 3], lengths [4])."""
    pose, masses, dump_pose, params = task
    v1, v2 = vturn_paths(pose, dump_pose, p=params)
    t1, w1 = path_time_work(v1, 0.0, approach_end=True, p=params)
    tw2 = np.array([path_time_work(v2, m, approach_end=False, p=params) for m in masses])
    return (t1, w1, tw2[:, 0], tw2[:, 1], np.stack([v1.switch, v2.switch]),
            np.concatenate([v1.lengths, v2.lengths]))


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
        rows = list(tqdm(ex.map(_solve_node, tasks, chunksize=4), total=len(tasks),
                         desc="V-turn table", unit="pose", disable=not progress,
                         file=sys.stderr))
    nx, ny, nt, nm = grid.shape
    cols = [np.array([r[k] for r in rows]) for k in range(6)]
    shapes = [(nx, ny, nt), (nx, ny, nt), (nx, ny, nt, nm), (nx, ny, nt, nm),
              (nx, ny, nt, 2, 3), (nx, ny, nt, 4)]
    arrays = {name: c.reshape(s) for name, c, s in zip(_ARRAYS, cols, shapes, strict=True)}
    attrs = {"built": time.strftime("%Y-%m-%d %H:%M:%S %z"),
             "build_seconds": round(time.perf_counter() - t0, 1), "build_workers": workers}
    return VTurnTable(grid=grid, param_hash=table_hash(params, grid, dump_pose), attrs=attrs,
                      **arrays)


# --- interpolation -----------------------------------------------------------------------


def _cell(axis: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower cell index [B] and fraction [B] in [0, 1] of values v on a sorted axis."""
    i = np.clip(np.searchsorted(axis, v, side="right") - 1, 0, len(axis) - 2)
    return i, (v - axis[i]) / (axis[i + 1] - axis[i])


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
