"""How smoothly the reference simulator answers the loading action (docs/simulator.md).

    python examples/action_smoothness.py [--poses 20] [--seed 0] [--plot F.png] [--json F]

At ``--poses`` poses on fresh and dug faces of piles 20, 21, ... (piles that
neither the tests nor the world model's data use), each a_load component is
swept over [0, 1] in steps of 0.01 with the others at the initial guess
[1, 0, 0.5, 0.5], and the relative change of M, T and W between neighbouring
steps is counted. The check (exit 1 if not): at least 99 % of steps change
each of M, T and W by at most 0.5 %. Every larger step is listed with the
event that ended the two loadings, so it can be traced to its cause.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

FIRST_PILE = 20  # piles 20.. are used by nothing else (tests: 0-9, study: 0-19, data: 100+)
STEP = 0.01
LIMIT = 0.005  # relative change between neighbouring steps
SHARE = 0.99  # of all steps


def poses(n: int, seed: int):
    """n (heightfield, pose, label) on fresh and dug faces: even i fresh, odd i after 2-6 digs."""
    from wlplan.models.listup import listup
    from wlplan.models.pile import reference_pile
    from wlplan.models.simulator import A_LOAD_INITIAL, simulate

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        pile = FIRST_PILE + i // 2
        hf = reference_pile(pile)
        cands = listup(hf)
        target = cands[int(rng.integers(len(cands)))]
        digs = 0 if i % 2 == 0 else int(rng.integers(2, 7))
        for _ in range(digs):
            q = listup(hf)
            j = int(np.argmin(np.linalg.norm(q[:, :2] - target[:2], axis=1)))
            hf = simulate(hf, q[j], A_LOAD_INITIAL).heightfield
        q = listup(hf)
        pose = q[int(np.argmin(np.linalg.norm(q[:, :2] - target[:2], axis=1)))]
        out.append((hf, pose, f"pile {pile}, {'fresh' if digs == 0 else f'after {digs} digs'}"))
    return out


def sweep(hf, pose):
    """[4, 101, 3] M kg, T s, W J along each component, and [4, 101] end events."""
    from wlplan.models.simulator import A_LOAD_INITIAL, simulate

    grid = np.round(np.arange(0.0, 1.0 + 1e-9, STEP), 2)
    mtw = np.zeros((4, len(grid), 3))
    events = np.empty((4, len(grid)), dtype=object)
    for c in range(4):
        for i, g in enumerate(grid):
            a = np.array(A_LOAD_INITIAL, dtype=float)
            a[c] = g
            r = simulate(hf, pose, a)
            mtw[c, i] = (r.mass, r.time, r.work)
            events[c, i] = r.event
    return grid, mtw, events


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", default=None, help="PNG of M, T, W along each component")
    ap.add_argument("--json", default=None, help="write every sweep to this JSON file")
    args = ap.parse_args(argv)
    if args.poses < 1:
        ap.error(f"--poses must be >= 1, got {args.poses}")
    t0 = time.perf_counter()
    sweeps = []
    for hf, pose, label in poses(args.poses, args.seed):
        grid, mtw, events = sweep(hf, pose)
        sweeps.append((label, pose, mtw, events))
    rel = np.stack([np.abs(np.diff(m, axis=1)) / np.maximum(np.abs(m[:, :-1]), 1e-9)
                    for _, _, m, _ in sweeps])  # [P, 4, 100, 3]
    steps = rel.shape[0] * rel.shape[1] * rel.shape[2]
    within = (rel <= LIMIT).reshape(-1, 3).mean(axis=0)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}; {args.poses} poses x 4 components x "
          f"{len(grid)} actions in {time.perf_counter() - t0:.0f} s")
    print(f"steps within {LIMIT:.1%}: M {within[0]:.2%}  T {within[1]:.2%}  W {within[2]:.2%} "
          f"of {steps}")
    names = "MTW"
    big = np.argwhere((rel > LIMIT).any(axis=3))
    for p, c, i in big:
        label, _, m, ev = sweeps[p]
        what = ", ".join(f"{names[q]} {rel[p, c, i, q]:+.1%}" for q in range(3)
                         if rel[p, c, i, q] > LIMIT)
        print(f"  {label}: p{c + 1} {grid[i]:.2f}->{grid[i + 1]:.2f}: {what} "
              f"(ended by {ev[c, i]} -> {ev[c, i + 1]})")
    ok = bool((within >= SHARE).all())
    print(f"check: each of M, T, W within {LIMIT:.1%} on >= {SHARE:.0%} of steps: {ok}")
    if args.plot:
        _plot(args.plot, grid, sweeps)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"grid": grid.tolist(), "sweeps": [
                {"label": lb, "pose": [float(v) for v in po], "mtw": m.tolist(),
                 "events": ev.tolist()} for lb, po, m, ev in sweeps]}, f)
    return 0 if ok else 1


def _plot(path, grid, sweeps) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 4, figsize=(13, 8), sharex=True)
    units = (("M [t]", 1e-3), ("T [s]", 1.0), ("W [MJ]", 1e-6))
    for _, _, m, _ in sweeps:
        for c in range(4):
            for q, (_, k) in enumerate(units):
                axes[q, c].plot(grid, m[c, :, q] * k, lw=0.8, alpha=0.7)
    for c in range(4):
        axes[0, c].set_title(f"along p{c + 1} (others at [1, 0, 0.5, 0.5])")
        axes[2, c].set_xlabel(f"p{c + 1}")
    for q, (name, _) in enumerate(units):
        axes[q, 0].set_ylabel(name)
    fig.suptitle(f"Simulator response to a_load at {len(sweeps)} poses "
                 "(python examples/action_smoothness.py)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
