"""Figures people look at: piles, candidates, dig sequences (matplotlib, Agg)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from models.heightfield import Heightfield
from models.scenario import Region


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
    x0, x1, y0, y1 = hf.extent
    im = ax.imshow(hf.z, origin="lower", extent=(x0, x1, y0, y1), cmap="terrain", vmin=0.0)
    fig.colorbar(im, ax=ax, label="soil height [m]", shrink=0.8)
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
