"""Pile-edge extraction and ``listup``: candidate dig poses along the edge (paper Alg. 1)."""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d
from wlplan.models.heightfield import Heightfield
from wlplan.models.scenario import DIG_REGION, Region

EDGE_HEIGHT = 0.05  # m; the pile edge is the toe contour where soil first exceeds 5 cm
EDGE_SMOOTHING = 1.0  # m, Gaussian σ along the edge for the heading (≈ 0.4 bucket widths)
SPACING = 1.0  # m between candidates along the edge (paper §5: 1 m, < bucket width)
_STEP = 0.1  # m, arc-length resampling step of the contour


def pile_edge(hf: Heightfield, *, edge_height: float = EDGE_HEIGHT) -> np.ndarray:
    """Outer edge of the largest pile on the map as a closed CCW polyline, [K, 2] world m.

    Resampled at 0.1 m arc length; starts at OpenCV's first contour point (the
    lowest-y, then lowest-x boundary cell), so the order is deterministic.
    Returns an empty [0, 2] array on a map without soil.
    """
    mask = (hf.z > edge_height).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    c = max(contours, key=cv2.contourArea)[:, 0, :].astype(np.float64)  # [K, 2] (col, row)
    if len(c) < 3:
        return np.zeros((0, 2))
    # Row index grows with y, so (col, row) maps to world (x, y) without a flip.
    xy = np.asarray(hf.origin) + hf.cell * c
    area2 = np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    if area2 < 0:
        xy = np.concatenate([xy[:1], xy[:0:-1]])  # CW -> CCW, keeping the start point
    return _resample_closed(xy, _STEP)


def _resample_closed(xy: np.ndarray, step: float) -> np.ndarray:
    closed = np.vstack([xy, xy[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(3, int(s[-1] / step))
    t = np.arange(n) * (s[-1] / n)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


def edge_headings(edge: np.ndarray, *, smoothing: float = EDGE_SMOOTHING) -> np.ndarray:
    """Heading [K] rad of the inward normal of a CCW edge polyline [K, 2] (smoothed)."""
    sigma = smoothing / _STEP
    # x and y smoothed in one call: scipy filters each line on its own, so this is the
    # two separate filters' result
    sxy = gaussian_filter1d(edge.T, sigma, axis=1, mode="wrap")
    t = np.empty_like(sxy)
    t[:, 1:-1] = sxy[:, 2:] - sxy[:, :-2]
    t[:, 0] = sxy[:, 1] - sxy[:, -1]
    t[:, -1] = sxy[:, 0] - sxy[:, -2]
    # For a counter-clockwise boundary the interior lies to the left of the tangent.
    return np.arctan2(t[1], t[0]) + math.pi / 2


def listup(
    hf: Heightfield,
    *,
    region: Region | None = DIG_REGION,
    spacing: float = SPACING,
    edge_height: float = EDGE_HEIGHT,
    smoothing: float = EDGE_SMOOTHING,
) -> np.ndarray:
    """Candidate dig poses along the pile edge inside ``region``, [I, 3] (x m, y m, θ rad).

    Each stretch of edge inside the region gets candidates ``spacing`` metres
    apart along the edge, centred in the stretch; headings are normal to the
    smoothed edge, pointing into the pile, wrapped to (-π, π]. Stretches are
    listed in CCW order along the edge, candidates in CCW order within each.
    ``region=None`` lists the whole edge.
    """
    edge = pile_edge(hf, edge_height=edge_height)
    if len(edge) == 0:
        return np.zeros((0, 3))
    heading = edge_headings(edge, smoothing=smoothing)
    inside = (
        np.ones(len(edge), bool) if region is None else region.contains(edge[:, 0], edge[:, 1])
    )
    poses = []
    for run in _runs(inside):
        length = len(run) * _STEP
        n = max(1, int(math.floor(length / spacing + 1e-9)))
        offsets = (length - (n - 1) * spacing) / 2 + spacing * np.arange(n)
        idx = run[np.minimum((offsets / _STEP).astype(int), len(run) - 1)]
        poses.extend(zip(edge[idx, 0], edge[idx, 1], heading[idx], strict=True))
    out = np.array(poses, dtype=np.float64).reshape(-1, 3)
    out[:, 2] = np.angle(np.exp(1j * out[:, 2]))
    return out


def _runs(inside: np.ndarray) -> list[np.ndarray]:
    """Index runs of consecutive True in a cyclic mask, each in CCW order."""
    n = len(inside)
    if inside.all():
        return [np.arange(n)]
    start = int(np.argmin(inside))  # an outside sample: no run wraps past it
    order = (start + np.arange(n)) % n
    flags = np.concatenate([[False], inside[order], [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(flags))  # run starts and ends, alternating
    return [order[a:b] for a, b in zip(edges[0::2], edges[1::2], strict=True)]
