"""The reference simulator's measurements behind docs/simulator.md (tables and a figure).

    python examples/simulator_card.py [--plot docs/figures/simulator_face_height.png]

1. Loaded mass, loading time and work against face height, 0.6–2.4 m, initial
   action [1, 0, 0.5, 0.5] at the toe of a noise-free 30° prism.
2. Six loadings at one spot of reference pile 0 (initial action): the loading
   after 0, 2, 4 and 6 earlier ones, and the best of 40 actions around the
   initial guess (±0.25, seed 0) at each of those states.
3. A slot against a face worked two buckets wide: 8 loadings at one line into
   pile 0, or alternating between two lines 2.6 m apart, with and without the
   side mechanisms (crescents loaded by flanks, side-plate friction).
4. The fullest bucket any of 300 random actions gets from a tall (2.4 m) face.
5. Soil conservation over 300 random loadings on the ten piles.
Every figure in the tables is a simulate() call; nothing is fitted or tuned here.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import platform
import sys

import numpy as np
from wlplan.models.heightfield import Heightfield
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.scenario import load_cost
from wlplan.models.simulator import A_LOAD_INITIAL, DEFAULT_PARAMS, simulate

FACE = (1.0, 1.0, math.pi / 2)  # toe of prism()'s front face, heading into it


def prism(height: float) -> Heightfield:
    """Noise-free trapezoidal pile ``height`` m tall with 30° faces on the reference map."""
    x = -16 + 0.1 * (np.arange(320) + 0.5)
    y = -6 + 0.1 * (np.arange(180) + 0.5)
    X, Y = np.meshgrid(x, y)
    d = np.minimum.reduce([X + 6, 12 - X, Y - 1, 10 - Y])
    return Heightfield(np.clip(d * math.tan(math.radians(30.0)), 0, height).astype(np.float32),
                       (float(x[0]), float(y[0])))


def cost(r) -> float:
    return float(load_cost(r.mass, r.time, r.work))


def face_heights():
    heights = np.round(np.arange(0.6, 2.41, 0.1), 2)
    return heights, [simulate(prism(h), FACE, A_LOAD_INITIAL) for h in heights]


def same_spot(n: int = 7):
    """[(loadings before, initial-action result, best-of-40 result)] at one spot of pile 0."""
    hf = reference_pile(0)
    target = listup(hf)[6]
    acts = np.clip(np.array(A_LOAD_INITIAL) + np.random.default_rng(0).uniform(-0.25, 0.25,
                                                                               (40, 4)), 0, 1)
    rows = []
    for k in range(n):
        q = listup(hf)
        pose = q[int(np.argmin(np.linalg.norm(q[:, :2] - target[:2], axis=1)))]
        r = simulate(hf, pose, A_LOAD_INITIAL)
        if k % 2 == 0:
            rows.append((k, r, min((simulate(hf, pose, a) for a in acts), key=cost)))
        hf = r.heightfield
    return rows


def _toe(hf: Heightfield, x0: float):
    x, y = hf.cell_centres()
    col = hf.z[:, int(np.argmin(np.abs(x - x0)))]
    return (x0, float(y[int(np.argmax(col > 0.05))]), math.pi / 2)


def slot_vs_wide(params, n: int = 8) -> tuple[float, float]:
    """Mean w'P_load of n loadings in one line (a slot) and in two lines 2.6 m apart."""
    out = []
    for lines in ([1.0], [1.0, 3.6]):
        hf, costs = reference_pile(0), []
        for k in range(n):
            r = simulate(hf, _toe(hf, lines[k % len(lines)]), A_LOAD_INITIAL, params=params)
            costs.append(cost(r))
            hf = r.heightfield
        out.append(float(np.mean(costs)))
    return out[0], out[1]


def fullest(n: int = 300):
    acts = np.random.default_rng(1).uniform(0.0, 1.0, (n, 4))
    rs = [(simulate(prism(2.4), FACE, a), a) for a in acts]
    return max(rs, key=lambda t: t[0].volume), float(np.median([r.volume for r, _ in rs]))


def conservation(n: int = 300) -> float:
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(n):
        hf = reference_pile(int(rng.integers(10)))
        cands = listup(hf)
        r = simulate(hf, cands[int(rng.integers(len(cands)))], rng.uniform(0, 1, 4))
        worst = max(worst, abs(r.balance) / max(r.volume, 1e-9))
    return worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", default=None, help="PNG of mass, time and work against height")
    args = ap.parse_args(argv)
    print(f"machine: {platform.machine()}, Python {platform.python_version()}")
    heights, rs = face_heights()
    print("\n| face height [m] | M [t] | T [s] | W [MJ] | spill [m³] |\n"
          "| --- | --- | --- | --- | --- |")
    for h, r in zip(heights, rs, strict=True):
        print(f"| {h:.1f} | {r.mass / 1e3:.2f} | {r.time:.1f} | {r.work / 1e6:.3f} | "
              f"{r.spilled:.2f} |")
    below = [r.mass for h, r in zip(heights, rs, strict=True) if h < 2.0]
    rising = all(b > a for a, b in zip(below, below[1:], strict=False))
    print(f"\nmass strictly increasing below 2.0 m: {rising}")
    print("\n| loadings before | initial action M / T / W | best of 40 M / T / W | "
          "w'P_load initial → best |\n| --- | --- | --- | --- |")
    for k, r, b in same_spot():
        print(f"| {k} | {r.mass / 1e3:.2f} t / {r.time:.1f} s / {r.work / 1e6:.3f} MJ | "
              f"{b.mass / 1e3:.2f} t / {b.time:.1f} s / {b.work / 1e6:.3f} MJ | "
              f"{cost(r):.3f} → {cost(b):.3f} |")
    print("\n| side mechanisms | slot: mean w'P_load | two buckets wide | slot costs |"
          "\n| --- | --- | --- | --- |")
    for name, p in (("on", DEFAULT_PARAMS),
                    ("off", dataclasses.replace(DEFAULT_PARAMS, crescent=0.0, wall_length=0.0))):
        s, w = slot_vs_wide(p)
        print(f"| {name} | {s:.3f} | {w:.3f} | {100 * (s / w - 1):+.1f} % |")
    (best, a), median = fullest()
    print(f"\nfullest bucket from a 2.4 m face, 300 random actions: {best.volume:.2f} m³ "
          f"({best.volume / DEFAULT_PARAMS.capacity:.0%} of heaped) at a_load "
          f"{np.round(a, 2).tolist()}; median {median:.2f} m³")
    print(f"worst |balance| / bucket volume over 300 random loadings: {conservation():.1e}")
    if args.plot:
        _plot(args.plot, heights, rs)
    return 0


def _plot(path, heights, rs) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), dpi=110, layout="constrained")
    for ax, (vals, label) in zip(axes, (([r.mass / 1e3 for r in rs], "loaded mass M [t]"),
                                        ([r.time for r in rs], "loading time T [s]"),
                                        ([r.work / 1e6 for r in rs], "loading work W [MJ]")),
                                 strict=True):
        ax.plot(heights, vals, "o-")
        ax.set(xlabel="face height [m]", ylabel=label)
        ax.axvline(1.8, ls=":", color="0.5")
    axes[0].axhline(DEFAULT_PARAMS.capacity * DEFAULT_PARAMS.density / 1e3, ls="--",
                    color="0.5", label="heaped capacity")
    axes[0].legend()
    fig.suptitle("Initial action [1, 0, 0.5, 0.5] at the toe of a 30° face "
                 "(python examples/simulator_card.py)")
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
