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
        for off, key, hatch in ((-0.2, "predicted", ""), (0.2, "executed", "//")):
            bottom = np.zeros(len(cycles))
            for s, col in colors.items():
                v = np.array([getattr(getattr(getattr(c, key), s), q) for c in cycles]) * scale
                if not v.any():
                    continue
                ax.bar(n + off, v, 0.38, bottom=bottom, color=col, hatch=hatch, ec="k", lw=0.3,
                       label=f"{s} ({key})" if q == "T_s" else None)
                bottom += v
        ax.set_ylabel(label)
    axes[2].set_xlabel("cycle (left bar: predicted, right bar, hatched: executed)")
    axes[0].set_title(f"{record.pile} · {record.strategy} d={record.depth}"
                      f"{' · closed loop' if record.closed_loop else ''}")
    fig.tight_layout()
    # below the axes, in the figure: the tight bbox then grows just enough to hold it
    fig.legend(*axes[1].get_legend_handles_labels(), fontsize=7, ncol=4, loc="upper center",
               bbox_to_anchor=(0.5, 0.0))
    return _save(fig, plt, path)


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


def _save(fig, plt, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
