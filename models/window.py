"""``cutout`` / ``replace``: heading-aligned local windows of the global heightfield (paper §4.1).

Window frame: row ``i`` runs forward along the dig heading, column ``j`` runs
across it from the machine's right to its left. Cell (i, j) has its centre at
local ``u = -back + (i + 0.5)·cell`` (forward) and ``v = -side/2 + (j + 0.5)·cell``
(left), i.e. at world ``x_dig + u·(cos θ, sin θ) + v·(-sin θ, cos θ)``.

Where the dig point sits:

* Φ window (52×52 over 5.2 m): ``back = 0``, so the dig point is on the
  window's back edge (row 0's rear boundary), between columns 25 and 26
  (centred across). The window reaches 5.2 m into the pile: the bucket's cut
  into a fresh face (the edge travels 3.0–4.4 m there; on a dug face the
  auto-dig crowds up to its 6 m limit) and the slope that settles into it.
  The spill in front of the face falls outside it, and with it the share of
  a loading's change that no window this size can hold both ends of
  (docs/world-model.md, "Where Φ's window sits").
* ψ window (36×36 over 3.6 m): ``back = 0.6 m``, the dig point between rows 5
  and 6 and between columns 17 and 18; the window reaches 3.0 m ahead, into
  the face the bucket meets (docs/world-model.md, "What limits ψ", on where
  this placement stands against others of the same size).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from wlplan.models.heightfield import Heightfield, check_pose


@dataclass(frozen=True)
class WindowSpec:
    """Size and placement of a local window (paper §4.1)."""

    n: int  # cells per side
    side: float  # m, side length
    back: float  # m of window behind the dig point along the heading

    @property
    def cell(self) -> float:
        return self.side / self.n


PHI_WINDOW = WindowSpec(n=52, side=5.2, back=0.0)  # pile-state predictor Φ
PSI_WINDOW = WindowSpec(n=36, side=3.6, back=0.6)  # performance predictor ψ


def windows_record() -> dict:
    """Each model window's cells per side, side (m) and metres behind the dig point, as a
    dataset store and the weights trained on it record them."""
    return {name: [spec.n, spec.side, spec.back]
            for name, spec in (("phi", PHI_WINDOW), ("psi", PSI_WINDOW))}


def _local_to_pixel(hf: Heightfield, pose, spec: WindowSpec) -> np.ndarray:
    """2×3 affine map from window pixel (j, i) to global pixel (col, row)."""
    x, y, th = pose
    c, s = np.cos(th), np.sin(th)
    k = spec.cell / hf.cell
    # World point of window pixel (j, i): p0 + i·k·f + j·k·l, with f forward, l left.
    u0, v0 = -spec.back + spec.cell / 2, -spec.side / 2 + spec.cell / 2
    px = (x + u0 * c - v0 * s - hf.origin[0]) / hf.cell
    py = (y + u0 * s + v0 * c - hf.origin[1]) / hf.cell
    return np.array([[-s * k, c * k, px], [c * k, s * k, py]], dtype=np.float64)


def cutout(hf: Heightfield, pose, spec: WindowSpec = PSI_WINDOW) -> np.ndarray:
    """The local window at ``pose`` (x m, y m, θ rad), [n, n] float32 metres.

    Bilinear resampling (OpenCV); the world outside the map reads as flat ground.
    """
    pose = check_pose(hf, pose)
    m = _local_to_pixel(hf, pose, spec)
    return cv2.warpAffine(
        hf.z, m, (spec.n, spec.n),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0,
    )


def cutouts(piles, poses: np.ndarray, spec: WindowSpec = PSI_WINDOW) -> np.ndarray:
    """:func:`cutout` of each (pile, pose) pair, [B, n, n] float32 metres, bit for bit.

    ``piles``: B heightfields (one object may repeat); ``poses``: [B, 3] (x m, y m,
    θ rad). The affine maps of all rows are computed at once (the same operations
    as ``_local_to_pixel``'s, elementwise), which is most of a cutout's cost.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    out = np.empty((len(poses), spec.n, spec.n), np.float32)
    if len(poses) == 0:
        return out
    x, y, th = poses.T
    ox = np.array([hf.origin[0] for hf in piles])
    oy = np.array([hf.origin[1] for hf in piles])
    cell = np.array([hf.cell for hf in piles])
    half = cell / 2
    nx = np.array([hf.shape[1] for hf in piles])
    ny = np.array([hf.shape[0] for hf in piles])
    ok = (np.isfinite(poses).all(axis=1) & (ox - half <= x) & (x <= ox + (nx - 1) * cell + half)
          & (oy - half <= y) & (y <= oy + (ny - 1) * cell + half))
    if not ok.all():
        i = int(np.argmin(ok))
        check_pose(piles[i], poses[i])  # raises, naming the pose
    c, s = np.cos(th), np.sin(th)
    k = spec.cell / cell
    u0, v0 = -spec.back + spec.cell / 2, -spec.side / 2 + spec.cell / 2
    m = np.empty((len(poses), 2, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = -s * k, c * k, (x + u0 * c - v0 * s - ox) / cell
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = c * k, s * k, (y + u0 * s + v0 * c - oy) / cell
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for i, hf in enumerate(piles):
        cv2.warpAffine(hf.z, m[i], (spec.n, spec.n), dst=out[i], flags=flags,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return out


def replace(
    hf: Heightfield, pose, window: np.ndarray, spec: WindowSpec = PHI_WINDOW
) -> Heightfield:
    """Write a predicted local window [n, n] (metres) back into the heightfield at ``pose``.

    Only the *change* against the current window is resampled onto the global
    grid (the window's :func:`footprint`), so an unchanged window leaves the map
    exactly as it was and detail finer than the window's resampling survives. The
    global change is corrected to the window's volume change, then heights are
    clipped at the ground.
    """
    z = replace_heights(hf, pose, window, spec)
    return hf if z is None else hf.with_z(z)


def replace_heights(hf: Heightfield, pose, window: np.ndarray, spec: WindowSpec = PHI_WINDOW,
                    *, before: np.ndarray | None = None) -> np.ndarray | None:
    """:func:`replace`'s new heights as a writable [ny, nx] float32 copy (metres), or None
    where the window is unchanged; ``before`` is ``cutout(hf, pose, spec)`` where the
    caller has it already."""
    pose = check_pose(hf, pose)
    window = np.asarray(window, dtype=np.float32)
    if window.shape != (spec.n, spec.n):
        raise ValueError(f"window must be {spec.n}x{spec.n}, got {window.shape}")
    if not np.isfinite(window).all():
        raise ValueError("window holds non-finite heights")
    delta_local = window - (cutout(hf, pose, spec) if before is None else before)
    if not delta_local.any():
        return None
    m_to_window = cv2.invertAffineTransform(_local_to_pixel(hf, pose, spec))
    iy0, iy1, ix0, ix1 = footprint(hf, pose, spec)
    # Resample onto the window's footprint only (a loading changes a few m² of a map
    # of ~600 m²): the map's pixel (ix0 + X, iy0 + Y) is the box's pixel (X, Y).
    m_box = m_to_window.copy()
    m_box[:, 2] += m_to_window[:, 0] * ix0 + m_to_window[:, 1] * iy0
    delta = cv2.warpAffine(
        delta_local, m_box, (ix1 - ix0, iy1 - iy0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0,
    ).astype(np.float64)
    want = float(delta_local.sum(dtype=np.float64)) * spec.cell**2 / hf.cell**2
    mag = np.abs(delta)
    if mag.sum() > 0:
        delta += (want - delta.sum()) * mag / mag.sum()
    z = np.array(hf.z, dtype=np.float32)
    z[iy0:iy1, ix0:ix1] = np.maximum(z[iy0:iy1, ix0:ix1] + delta, 0.0)
    return z


def footprint(hf: Heightfield, pose, spec: WindowSpec = PHI_WINDOW, *,
              margin: float | None = None) -> tuple[int, int, int, int]:
    """Index box (iy0, iy1, ix0, ix1) of the map cells within ``margin`` metres of the
    window at ``pose``, clipped to the map.

    The default margin is the reach of bilinear resampling: one window cell past
    the window's edge, and one map cell more for the cell centres.
    """
    x, y, th = check_pose(hf, pose)
    m = spec.cell + hf.cell if margin is None else margin
    c, s = math.cos(th), math.sin(th)
    us, vs = (-spec.back, spec.side - spec.back), (-spec.side / 2, spec.side / 2)
    wx = [x + u * c - v * s for u in us for v in vs]
    wy = [y + u * s + v * c for u in us for v in vs]
    ny, nx = hf.shape
    ix0 = max(int(math.floor((min(wx) - m - hf.origin[0]) / hf.cell)), 0)
    ix1 = min(int(math.ceil((max(wx) + m - hf.origin[0]) / hf.cell)) + 1, nx)
    iy0 = max(int(math.floor((min(wy) - m - hf.origin[1]) / hf.cell)), 0)
    iy1 = min(int(math.ceil((max(wy) + m - hf.origin[1]) / hf.cell)) + 1, ny)
    return iy0, iy1, ix0, ix1
