"""Figures people look at: piles, candidates, dig sequences (matplotlib, Agg)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from wlplan.models.heightfield import Heightfield
from wlplan.models.scenario import Region


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_pile(
    hf: Heightfield,
    path: Path,
    *,
    region: Region | None = None,
    receiver=None,
    candidates: np.ndarray | None = None,
    title: str = "",
    bucket_width: float = 2.6,
) -> Path:
    """Render a heightfield [m] as a PNG with dig region, receiver and candidate poses."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 6), dpi=110)
    im = _draw_pile(ax, hf, region=region, receiver=receiver, candidates=candidates,
                    title=title, bucket_width=bucket_width)
    fig.colorbar(im, ax=ax, label="soil height [m]", shrink=0.8)
    return _save(fig, plt, path)


def plot_pile_pair(left: Heightfield, right: Heightfield, path: Path, *, region=None,
                   receiver=None, title: str = "", titles=("", "")) -> Path:
    """Two heightfields [m] side by side on one colour scale (e.g. predicted | executed)."""
    plt = _pyplot()
    # constrained: the suptitle and shared colorbar sit next to the equal-aspect panels
    fig, axes = plt.subplots(1, 2, figsize=(15, 4.2), dpi=110, sharey=True, layout="constrained")
    vmax = max(float(left.z.max()), float(right.z.max()), 1e-6)
    for ax, hf, t in zip(axes, (left, right), titles, strict=True):
        im = _draw_pile(ax, hf, region=region, receiver=receiver, title=t, vmax=vmax)
    axes[1].set_ylabel("")
    axes[1].get_legend().remove()  # the same entries as the left panel's
    fig.colorbar(im, ax=axes, label="soil height [m]", shrink=0.8)
    fig.suptitle(title)
    return _save(fig, plt, path)


def _draw_pile(ax, hf: Heightfield, *, region=None, receiver=None, candidates=None,
               title: str = "", bucket_width: float = 2.6, vmax=None):
    """One heightfield with its overlays into ``ax``; returns the image (for a colorbar)."""
    plt = _pyplot()
    x0, x1, y0, y1 = hf.extent
    im = ax.imshow(hf.z, origin="lower", extent=(x0, x1, y0, y1), cmap="terrain", vmin=0.0,
                   vmax=vmax)
    ax.contour(*np.meshgrid(*hf.cell_centres()), hf.z, levels=[0.05, 0.5, 1.0, 1.5],
               colors="k", linewidths=0.4, alpha=0.6)
    if region is not None:
        ax.add_patch(plt.Rectangle((region.x_min, region.y_min), region.x_max - region.x_min,
                                   region.y_max - region.y_min, fill=False, ec="tab:red",
                                   lw=1.5, ls="--", label="dig region"))
    if receiver is not None:
        rx, ry, rt = receiver
        ax.plot(rx, ry, "s", color="tab:purple", ms=10, label="receiver (dump)")
        ax.arrow(rx, ry, 1.5 * math.cos(rt), 1.5 * math.sin(rt), width=0.08, color="tab:purple")
    if candidates is not None and len(candidates):
        c = np.asarray(candidates)
        ax.quiver(c[:, 0], c[:, 1], np.cos(c[:, 2]), np.sin(c[:, 2]), color="tab:blue",
                  scale=25, width=0.004, label=f"listup candidates ({len(c)})")
        for i, (cx, cy, _) in enumerate(c):
            ax.annotate(str(i), (cx, cy), textcoords="offset points", xytext=(0, -10),
                        ha="center", fontsize=7, color="tab:blue")
    if region is not None:
        bx, by = region.x_max - bucket_width, region.y_min - 1.2
        ax.plot([bx, bx + bucket_width], [by, by], color="k", lw=4)
        ax.annotate("bucket width", (bx + bucket_width / 2, by), textcoords="offset points",
                    xytext=(0, -12), ha="center", fontsize=8)
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return im


def plot_subtasks(record, path: Path) -> Path:
    """Per-cycle mass, time and work split by subtask, predicted vs executed (paper Fig. 4),
    of a SearchRecord."""
    plt = _pyplot()
    cycles = record.cycles
    n = np.arange(1, len(cycles) + 1)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), dpi=110, sharex=True)
    colors = {"load": "tab:brown", "vturn1": "tab:orange", "vturn2": "tab:cyan", "dump": "0.6"}
    for ax, (q, label, scale) in zip(
        axes, (("M_kg", "mass [t]", 1e-3), ("T_s", "time [s]", 1.0), ("W_J", "work [MJ]", 1e-6)),
        strict=True,
    ):
        for off, key, hatch in ((-0.2, "predicted", None), (0.2, "executed", "//")):
            bottom = np.zeros(len(cycles))
            for s, col in colors.items():
                v = np.array([getattr(getattr(getattr(c, key), s), q) for c in cycles]) * scale
                if not v.any():
                    continue
                ax.add_collection(_bars(n + off, v, bottom, 0.38, color=col, hatch=hatch,
                                        label=f"{s} ({key})" if q == "T_s" else None))
                bottom += v
        ax.autoscale_view()
        ax.set_ylabel(label)
    axes[2].set_xlabel("cycle (left bar: predicted, right bar, hatched: executed)")
    axes[0].set_title(f"{record.pile} · {record.strategy} d={record.depth}"
                      f"{' · closed loop' if record.closed_loop else ''}")
    fig.tight_layout()
    # below the axes, in the figure: the tight bbox then grows just enough to hold it
    fig.legend(*axes[1].get_legend_handles_labels(), fontsize=7, ncol=4, loc="upper center",
               bbox_to_anchor=(0.5, 0.0))
    return _save(fig, plt, path)


def _bars(x: np.ndarray, height: np.ndarray, bottom: np.ndarray, width: float, *, color,
          hatch: str | None, label: str | None):
    """Bars [n] centred at ``x`` from ``bottom`` up by ``height`` as one collection: the
    pixels of ``ax.bar`` with the same arguments (edges black, 0.3 pt; y = 0 sticky), at a
    fraction of its cost (one artist, not n)."""
    from matplotlib.collections import PolyCollection

    x0, x1, top = x - width / 2, x + width / 2, bottom + height
    verts = np.stack([np.c_[x0, bottom], np.c_[x0, top], np.c_[x1, top], np.c_[x1, bottom]], 1)
    bars = PolyCollection(verts, facecolors=color, edgecolors="k", linewidths=0.3,
                          hatch=hatch, label=label)
    bars.sticky_edges.y.append(0.0)
    return bars


def plot_dig_sequence(hf: Heightfield, record, path: Path, *, region=None,
                      receiver=None) -> Path:
    """The dig poses of a SearchRecord in order over the initial pile (paper Fig. 9)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 5), dpi=110)
    x0, x1, y0, y1 = hf.extent
    ax.imshow(hf.z, origin="lower", extent=(x0, x1, y0, y1), cmap="terrain", vmin=0.0)
    poses = np.array([c.dig_pose.rad() for c in record.cycles])
    ax.plot(poses[:, 0], poses[:, 1], "-", color="k", lw=0.8, alpha=0.6)
    sc = ax.scatter(poses[:, 0], poses[:, 1], c=np.arange(len(poses)) + 1, cmap="plasma",
                    s=50, zorder=3, ec="k")
    ax.quiver(poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2]),
              color="k", scale=30, width=0.003)
    for (px, py), (lx, ly), cycles in _label_spots(poses, 0.025 * (x1 - x0)):
        ax.annotate(",".join(map(str, cycles)), (px, py), xytext=(lx, ly), fontsize=7,
                    ha="center", va="center", zorder=4,
                    bbox=dict(boxstyle="round,pad=0.15", fc="w", ec="none", alpha=0.75))
    fig.colorbar(sc, ax=ax, label="cycle")
    if region is not None:
        ax.add_patch(plt.Rectangle((region.x_min, region.y_min), region.x_max - region.x_min,
                                   region.y_max - region.y_min, fill=False, ec="tab:red", ls="--",
                                   label="dig region"))
    if receiver is not None:
        ax.plot(receiver[0], receiver[1], "s", color="tab:purple", ms=9, label="receiver (dump)")
    if region is not None or receiver is not None:
        ax.legend(loc="upper left", fontsize=8)
    lo_x = min(region.x_min if region else x0, poses[:, 0].min(),
               receiver[0] if receiver is not None else x1) - 2
    ax.set_xlim(max(lo_x, x0), x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"dig sequence: {record.strategy} d={record.depth}")
    return _save(fig, plt, path)


def _label_spots(poses: np.ndarray, r: float, near: float = 0.3) -> list:
    """[(pose x, y), (label x, y), cycles] for dig poses [n, 3] (m, m, rad): poses within
    ``near`` m share one label "5,6,7", and each label sits ``r`` m off its pose on the side
    farthest from the other poses, their heading arrows and the labels placed before it, so
    a dense sequence stays readable. Cycles count from 1."""
    groups: list[tuple[tuple, list[int]]] = []
    for i, (x, y, _) in enumerate(poses):
        for (gx, gy), cycles in groups:
            if math.hypot(x - gx, y - gy) <= near:
                cycles.append(i + 1)
                break
        else:
            groups.append(((float(x), float(y)), [i + 1]))
    heads = poses[:, :2] + 4 * r * np.c_[np.cos(poses[:, 2]), np.sin(poses[:, 2])] / 3
    avoid = [*poses[:, :2], *(poses[:, :2] + heads) / 2, *heads]  # poses, arrow mid, tips
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    out = []
    for (gx, gy), cycles in groups:
        spots = np.c_[gx + r * np.cos(angles), gy + r * np.sin(angles)]
        d = np.linalg.norm(spots[:, None] - np.asarray(avoid)[None], axis=2).min(axis=1)
        best = tuple(spots[int(np.argmax(d))])
        avoid.append(np.array(best))
        out.append(((gx, gy), best, cycles))
    return out


def _save(fig, plt, path):
    """Save ``fig`` as a PNG at ``path``, or into ``path`` where it is a binary file object
    (``io.BytesIO``: a figure drawn on a worker travels back as its bytes)."""
    if not hasattr(path, "write"):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def plot_loading(before: Heightfield, pose, a_load, result, path: Path, *, params=None,
                 title: str = "") -> Path:
    """One loading as time series beside the cut it leaves (``wlplan simulate --plot``).

    ``result`` is a LoadingResult with its trace (models.simulator.simulate(trace=True)).
    Panels: the edge's path through the face (section along the dig heading, before and
    after), the dig force against the controller's thresholds and the traction, the
    lift and curl rates, the fill against the heaped capacity, the engine's power
    split, and a plan view of the height change [m].
    """
    from wlplan.models.simulator import DEFAULT_PARAMS, controller

    p = params or DEFAULT_PARAMS
    tr = result.trace
    plt = _pyplot()
    fig = plt.figure(figsize=(14, 7.5), dpi=110, layout="constrained")
    grid = fig.add_gridspec(2, 3)
    x, y, th = (float(v) for v in pose)
    u = np.linspace(-1.5, max(float(tr["s_edge"].max()), 1.0) + 2.0, 300)
    ax = fig.add_subplot(grid[0, 0])
    for hf, style, label in ((before, "-", "surface before"),
                             (result.heightfield, "--", "after (settled, apron)")):
        ax.plot(u, _section(hf, x, y, th, u), style, color="0.3", label=label)
    sc = ax.scatter(tr["s_edge"], tr["z_edge"], c=tr["t"], s=6, cmap="viridis", zorder=3)
    fig.colorbar(sc, ax=ax, label="time [s]", shrink=0.8)
    ax.set(xlabel="along the dig heading from the dig point [m]", ylabel="height [m]",
           title="cutting edge through the face")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper left", fontsize=8)
    thr = controller(a_load, p)
    ax = fig.add_subplot(grid[0, 1])
    ax.plot(tr["t"], tr["force"] / 1e3, label="soil resistance")
    ax.plot(tr["t"], tr["traction"] / 1e3, label="tractive force")
    ax.plot(tr["t"], tr["traction_limit"] / 1e3, ":", color="0.4", lw=1,
            label="traction limit (ground)")
    for value, label, style in ((thr[0], "lift threshold", "--"),
                                (thr[2], "curl threshold", "-.")):
        ax.axhline(value / 1e3, ls=style, color="0.4", lw=1, label=label)
    ax.set(xlabel="time [s]", ylabel="force [kN]", title="dig force and the machine's limits")
    ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[0, 2])
    ax.plot(tr["t"], tr["lift"], label="boom lift [m/s]")
    ax.plot(tr["t"], tr["curl"], label="bucket curl [rad/s]")
    ax.plot(tr["t"], tr["v"], label="machine speed [m/s]", alpha=0.6)
    ax.set(xlabel="time [s]", title="controller and machine")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[1, 0])
    ax.plot(tr["t"], tr["volume"], label="in the bucket")
    ax.axhline(p.capacity, ls=":", color="0.4", label=f"heaped capacity {p.capacity:g} m³")
    ax.set(xlabel="time [s]", ylabel="volume [m³]",
           title=f"fill: {result.mass / 1e3:.2f} t, {result.spilled:.2f} m³ spilled")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[1, 1])
    ax.plot(tr["t"], tr["p_trac"] / 1e3, label="engine power to the converter")
    ax.plot(tr["t"], tr["p_hyd"] / 1e3, label="hydraulic power at the cylinders")
    ax.axhline(p.engine_power / 1e3, ls=":", color="0.4", label="engine power")
    ax.set(xlabel="time [s]", ylabel="power [kW]", title="where the engine's power goes")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[1, 2])
    _draw_cut(ax, fig, before, result.heightfield, (x, y, th))
    fig.suptitle(title or f"M {result.mass / 1e3:.2f} t   T {result.time:.1f} s   "
                 f"W {result.work / 1e6:.3f} MJ   (dig ended by {result.event})")
    return _save(fig, plt, path)


def _section(hf: Heightfield, x: float, y: float, th: float, u: np.ndarray) -> np.ndarray:
    """Heights [m] along the dig heading through (x, y), bilinear, at distances u [m]."""
    from scipy.ndimage import map_coordinates

    wx, wy = x + u * math.cos(th), y + u * math.sin(th)
    rows = (wy - hf.origin[1]) / hf.cell
    cols = (wx - hf.origin[0]) / hf.cell
    return map_coordinates(hf.z.astype(np.float64), [rows, cols], order=1, mode="nearest")


def _draw_cut(ax, fig, before: Heightfield, after: Heightfield, pose) -> None:
    """Plan view of after − before [m] around the dig pose, with the heading."""
    x, y, th = pose
    xs, ys = before.cell_centres()
    box = (np.abs(xs - x) <= 5.0)[None, :] & (np.abs(ys - y) <= 5.0)[:, None]
    iy, ix = np.nonzero(box)
    dz = (after.z.astype(np.float64) - before.z)[iy.min():iy.max() + 1, ix.min():ix.max() + 1]
    ext = (xs[ix.min()] - before.cell / 2, xs[ix.max()] + before.cell / 2,
           ys[iy.min()] - before.cell / 2, ys[iy.max()] + before.cell / 2)
    lim = max(float(np.abs(dz).max()), 1e-3)
    im = ax.imshow(dz, origin="lower", extent=ext, cmap="RdBu", vmin=-lim, vmax=lim)
    fig.colorbar(im, ax=ax, label="height change [m] (red: removed, blue: added)", shrink=0.9)
    ax.arrow(x, y, 1.5 * math.cos(th), 1.5 * math.sin(th), width=0.05, color="k")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="the cut, the apron and the settled face")
    ax.set_aspect("equal")
