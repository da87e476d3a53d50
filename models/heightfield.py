"""The pile state: a heightfield on a regular 0.1 m grid (SPEC §1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from wlplan.models.errors import InputError

# A gravel pile for a wheel loader is a few metres high; far above this a file holds
# something else (millimetres, or garbage), and the physics would run on nonsense.
MAX_HEIGHT = 100.0  # m

CELL = 0.1  # m, grid spacing of every heightfield (SPEC §1)


@dataclass(frozen=True)
class Heightfield:
    """A validated pile state.

    ``z[iy, ix]`` is the soil height above flat ground at the centre of the cell
    whose world position is ``origin + (ix, iy) * cell``.
    """

    z: np.ndarray  # [ny, nx] float32, metres above ground, finite and >= 0
    origin: tuple[float, float]  # world (x, y) of the centre of cell [0, 0], metres
    cell: float = CELL  # metres

    def __post_init__(self) -> None:
        z = np.asarray(self.z)
        if z.ndim != 2:
            raise InputError(f"heightfield must be 2-D [ny, nx], got shape {z.shape}")
        if min(z.shape) < 2:
            raise InputError(f"heightfield must be at least 2x2 cells, got shape {z.shape}")
        _check_heights(z)
        if not (np.isfinite(self.origin[0]) and np.isfinite(self.origin[1])):
            raise InputError(f"heightfield origin must be finite, got {self.origin}")
        if not self.cell > 0:
            raise InputError(f"cell size must be positive, got {self.cell}")
        z = np.ascontiguousarray(z, dtype=np.float32)
        z.flags.writeable = False  # a state is a value: copies change, states do not
        object.__setattr__(self, "z", z)
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @property
    def shape(self) -> tuple[int, int]:
        return self.z.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map's outer cell edges, metres."""
        ny, nx = self.shape
        h = self.cell / 2
        x0, y0 = self.origin
        return (x0 - h, x0 + (nx - 1) * self.cell + h, y0 - h, y0 + (ny - 1) * self.cell + h)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """True when (x, y) lies on the map at least ``margin`` metres from its border."""
        x_min, x_max, y_min, y_max = self.extent
        return (x_min + margin <= x <= x_max - margin) and (y_min + margin <= y <= y_max - margin)

    def volume(self) -> float:
        """Soil volume on the map, m³ (float64 sum: float32 would lose ~1e-4 of it)."""
        return float(self.z.sum(dtype=np.float64)) * self.cell * self.cell

    def with_z(self, z: np.ndarray) -> Heightfield:
        """The same grid holding new heights (validated)."""
        return Heightfield(z, self.origin, self.cell)

    def with_box(self, r0: int, c0: int, box: np.ndarray) -> Heightfield:
        """This state with the cells [r0 : r0 + h, c0 : c0 + w] set to ``box`` [h, w] m.

        Only the box is checked: the rest is this state's, checked already. A worker
        sends a child as the box a loading changed (``workers.evaluation.diff_patch``),
        and checking the whole map again per child cost the coordinator ~0.2 ms.
        """
        box = np.asarray(box)
        _check_heights(box)
        z = self.z.copy()
        z[r0 : r0 + box.shape[0], c0 : c0 + box.shape[1]] = box
        z.flags.writeable = False
        out = object.__new__(Heightfield)
        for name, value in (("z", z), ("origin", self.origin), ("cell", self.cell)):
            object.__setattr__(out, name, value)
        return out

    def patched(self, r0: int, c0: int, box: np.ndarray) -> Heightfield:
        """:meth:`with_box`, with the heights made only where they are read.

        The state is held as this one and the box (a few KB against the map's 230 KB):
        the coordinator rebuilds every child a worker sends and every one the cache
        hits, yet reads none of their heights, and a batch of them pickles to the
        workers as each distinct ancestor's map once plus the boxes. ``z`` is the
        ancestor's map copied once with the boxes set in order, kept on first use.
        """
        box = np.asarray(box, np.float32).view()  # a read-only view: the caller's stays as it is
        _check_heights(box)
        ny, nx = self.shape
        if not (0 <= r0 and 0 <= c0 and r0 + box.shape[0] <= ny and c0 + box.shape[1] <= nx):
            raise ValueError(f"box {box.shape} at ({r0}, {c0}) is off the {ny} x {nx} map")
        box.flags.writeable = False
        return _Patched._make(self, int(r0), int(c0), box, self.origin, self.cell)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """World x [nx] and y [ny] of the cell centres, metres."""
        ny, nx = self.z.shape
        x = self.origin[0] + self.cell * np.arange(nx)
        return x, self.origin[1] + self.cell * np.arange(ny)


class _Patched(Heightfield):
    """A state held as its parent state and the box [h, w] m set at (r0, c0)
    (:meth:`Heightfield.patched`); ``z`` [ny, nx] is made on first read and kept."""

    @property
    def z(self) -> np.ndarray:
        d = self.__dict__
        z = d.get("_z")
        if z is None:
            chain, node = [], self  # the boxes up to the nearest state whose map exists
            while isinstance(node, _Patched) and node.__dict__.get("_z") is None:
                chain.append(node)
                node = node.__dict__["_base"]
            z = node.z.copy()
            for link in reversed(chain):
                r0, c0, box = link.__dict__["_at"]
                z[r0 : r0 + box.shape[0], c0 : c0 + box.shape[1]] = box
            z.flags.writeable = False
            d["_z"] = z
        return z

    @property
    def shape(self) -> tuple[int, int]:
        return self.__dict__["_shape"]

    @classmethod
    def _make(cls, base, r0, c0, box, origin, cell, digests=None) -> _Patched:
        out = object.__new__(cls)
        d = out.__dict__
        d["_base"], d["_at"], d["_shape"] = base, (r0, c0, box), base.shape
        d["origin"], d["cell"] = origin, cell
        if digests is not None:
            d["_content_hash"], d["_entry_digest"] = digests
        return out

    def __reduce__(self):
        # The parent and the box, never the made map: states that share ancestors pickle
        # (into one call's payload for a worker) with each ancestor's map once.
        d = self.__dict__
        digests = (d["_content_hash"], d["_entry_digest"]) if "_content_hash" in d else None
        # The box goes in-band, as bytes: an array would be an out-of-band buffer of Ray's
        # serialiser, whose per-buffer cost is many times a small box's copy.
        r0, c0, box = d["_at"]
        return _patched_from_bytes, (d["_base"], r0, c0, box.tobytes(), box.shape, self.origin,
                                     self.cell, digests)


def _patched_from_bytes(base, r0, c0, data, shape, origin, cell, digests) -> _Patched:
    """Inverse of ``_Patched.__reduce__``."""
    box = np.frombuffer(data, np.float32).reshape(shape)  # read-only: it views ``data``
    return _Patched._make(base, r0, c0, box, origin, cell, digests)


def _check_heights(z: np.ndarray) -> None:
    """Heights [m] that a state may hold: real, finite, in [0, MAX_HEIGHT]."""
    if not np.issubdtype(z.dtype, np.number) or np.issubdtype(z.dtype, np.complexfloating):
        raise InputError(f"heightfield must hold real numbers, got dtype {z.dtype}")
    # Two passes where all is well (a NaN fails both comparisons); the error's details below.
    if z.size == 0 or (z.min() >= 0 and z.max() <= MAX_HEIGHT):
        return
    bad = ~np.isfinite(z)
    if bad.any():
        iy, ix = np.argwhere(bad)[0]
        raise InputError(
            f"heightfield has {int(bad.sum())} non-finite cells (first at iy={iy}, ix={ix})"
        )
    if (z < 0).any():
        iy, ix = np.argwhere(z < 0)[0]
        raise InputError(
            f"heightfield has negative heights (min {float(z.min()):.4g} m at iy={iy}, ix={ix})"
        )
    if (z > MAX_HEIGHT).any():
        iy, ix = np.argwhere(z > MAX_HEIGHT)[0]
        raise InputError(
            f"heightfield has heights above {MAX_HEIGHT:g} m (max {float(z.max()):.4g} m at "
            f"iy={iy}, ix={ix}): heights are metres above the ground plane"
        )


def check_pose(hf: Heightfield, pose, *, margin: float = 0.0, what: str = "dig pose") -> tuple:
    """Validate a pose (x, y, θ) [m, m, rad] against the map; return it as floats."""
    try:
        x, y, th = (float(v) for v in pose)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be three numbers (x, y, theta), got {pose!r}") from None
    if not all(np.isfinite((x, y, th))):
        raise InputError(f"{what} must be finite, got ({x}, {y}, {th})")
    if not hf.contains(x, y, margin):
        x_min, x_max, y_min, y_max = hf.extent
        raise InputError(
            f"{what} ({x:.4g}, {y:.4g}) is off the map or within {margin:.1f} m of its border "
            f"(map x {x_min:.1f}..{x_max:.1f} m, y {y_min:.1f}..{y_max:.1f} m)"
        )
    return x, y, th
