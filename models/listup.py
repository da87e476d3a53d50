"""Pile-edge extraction and ``listup``: candidate dig poses along the edge (paper Alg. 1)."""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
from wlplan.models.heightfield import Heightfield
from wlplan.models.jit import jit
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
    c = contours[0] if len(contours) == 1 else max(contours, key=cv2.contourArea)
    if len(c) < 3:
        return np.zeros((0, 2))
    # Row index grows with y, so (col, row) maps to world (x, y) without a flip. The
    # polyline closed by its first point: shoelace area, then the arc length.
    closed = np.empty((len(c) + 1, 2))
    np.multiply(c[:, 0, :], hf.cell, out=closed[:-1])
    closed[:-1] += np.asarray(hf.origin)
    closed[-1] = closed[0]
    x, y = closed[:, 0], closed[:, 1]
    area2 = np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])
    if area2 < 0:  # CW -> CCW, keeping the start point
        closed[1:-1] = closed[-2:0:-1].copy()
    return _resample_closed(closed, _STEP)


def _resample_closed(closed: np.ndarray, step: float) -> np.ndarray:
    """A closed polyline [K + 1, 2] (last point = first) resampled at ``step`` arc length,
    [n, 2] (the closing point not repeated)."""
    d = closed[1:] - closed[:-1]
    s = np.empty(len(closed))
    s[0] = 0.0
    np.cumsum(np.hypot(d[:, 0], d[:, 1]), out=s[1:])
    n = max(3, int(s[-1] / step))
    t = np.arange(n) * (s[-1] / n)
    out = np.empty((n, 2))
    out[:, 0] = np.interp(t, s, closed[:, 0])
    out[:, 1] = np.interp(t, s, closed[:, 1])
    return out


@functools.lru_cache(maxsize=8)
def _smoothing_weights(sigma: float) -> np.ndarray:
    """The correlation weights [2r + 1] of ``scipy.ndimage.gaussian_filter1d(·, sigma)``
    (its default truncation at 4 σ), computed as scipy computes them (tested)."""
    radius = int(4.0 * sigma + 0.5)
    x = np.arange(-radius, radius + 1)
    w = np.exp(-0.5 / (sigma * sigma) * x**2)
    return (w / w.sum())[::-1]


def _smoothed(edge: np.ndarray, smoothing: float) -> np.ndarray:
    """x and y of an edge polyline [K, 2] smoothed along it, [2, K]: equal, bit for bit
    (tested), to ``scipy.ndimage.gaussian_filter1d(edge.T, σ, axis=1, mode="wrap")`` with
    σ = ``smoothing`` / 0.1 m, without importing scipy.ndimage (0.4 s of the start of
    every process that plans)."""
    xy = np.ascontiguousarray(edge.T, dtype=np.float64)
    out = np.empty_like(xy)
    _wrap_correlate_symmetric(xy, _smoothing_weights(smoothing / _STEP), out)
    return out


@jit
def _wrap_correlate_symmetric(x, w, out):  # pragma: no cover - compiled
    # scipy.ndimage.correlate1d's loop for a symmetric kernel w [2r + 1] along the rows of
    # x [n, K], periodic: the centre, then the pairs x[i - k] + x[i + k] from the
    # outermost in, so the sums are scipy's to the bit
    r = len(w) // 2
    n, length = x.shape
    line = np.empty(length + 2 * r)
    for row in range(n):
        for j in range(length + 2 * r):  # the row extended periodically by r each side
            line[j] = x[row, (j - r) % length]
        for i in range(length):
            c = i + r
            acc = line[c] * w[r]
            for k in range(r, 0, -1):
                acc += (line[c - k] + line[c + k]) * w[r - k]
            out[row, i] = acc


def edge_headings(edge: np.ndarray, *, smoothing: float = EDGE_SMOOTHING) -> np.ndarray:
    """Heading [K] rad of the inward normal of a CCW edge polyline [K, 2] (smoothed)."""
    return _headings_at(_smoothed(edge, smoothing), np.arange(len(edge)))


def _headings_at(sxy: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Inward-normal headings [len(idx)] rad at samples ``idx`` of a smoothed CCW edge
    ``sxy`` [2, K]: the central difference of the neighbours, cyclic."""
    k = sxy.shape[1]
    nxt, prv = (idx + 1) % k, (idx - 1) % k
    # For a counter-clockwise boundary the interior lies to the left of the tangent.
    return np.arctan2(sxy[1, nxt] - sxy[1, prv], sxy[0, nxt] - sxy[0, prv]) + math.pi / 2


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
    inside = (
        np.ones(len(edge), bool) if region is None else region.contains(edge[:, 0], edge[:, 1])
    )
    picks = []
    for run in _runs(inside):
        length = len(run) * _STEP
        n = max(1, int(math.floor(length / spacing + 1e-9)))
        offsets = (length - (n - 1) * spacing) / 2 + spacing * np.arange(n)
        picks.append(run[np.minimum((offsets / _STEP).astype(int), len(run) - 1)])
    if not picks:
        return np.zeros((0, 3))
    idx = np.concatenate(picks)
    out = np.empty((len(idx), 3))
    out[:, :2] = edge[idx]
    # headings only where candidates stand; wrapped to (-π, π]
    out[:, 2] = np.angle(np.exp(1j * _headings_at(_smoothed(edge, smoothing), idx)))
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
