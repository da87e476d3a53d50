"""Where ψ's error lies: by how far the bucket reached (docs/world-model.md, "What limits ψ")

    python examples/psi_reach.py [--piles 30] [--first 2000000] [--json F]

Draws loadings as ``wlplan dataset`` does (a chain of 30 random loadings per pile,
10 of its poses loaded with the dataset's 5 actions) on ``--piles`` piles nobody
trained on (seeds from ``--first``), executes each in the simulator with its trace,
and compares the shipped ψ's M with the executed one, grouped by face (fresh: the
pile's first loading; dug: any later one) and by the edge's reach: the farthest the
cutting edge travelled past the dig point, m. ψ's window ends 3.0 m ahead of the dig
point (Φ's 5.2 m); the auto-dig stops the machine at the latest 6 m past it.

Output: one table on stdout (per group its share of the face's loadings, the
executed M as mean ± standard deviation, ψ's relative error in M), with
``--json F`` the same as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

REACH_BINS = (0.0, 3.0, 5.2, 5.99, 6.01)  # m: inside ψ's window, inside Φ's, beyond, the limit
BIN_NAMES = ("< 3.0 m (inside ψ's window)", "3.0–5.2 m (inside Φ's)", "5.2–6 m",
             "6 m (the auto-dig's limit)")


def loadings(piles: range) -> np.ndarray:
    """Rows (step, reach m, executed M kg, ψ's M kg) of the dataset-like loadings."""
    import torch
    from wlplan.models.dataset import random_poses
    from wlplan.models.simulator import simulate
    from wlplan.models.training import load_networks
    from wlplan.models.window import PSI_WINDOW, cutout

    torch.set_num_threads(1)
    _, psi, _ = load_networks(Path(__file__).resolve().parents[1] / "models" / "weights")
    rows = []
    for p in piles:
        for step, hf, pose, acts, _ in random_poses(p, rng_seed=0, chain=30, poses=10,
                                                    actions=5):
            h = torch.from_numpy(np.repeat(cutout(hf, pose, PSI_WINDOW)[None], len(acts), 0))
            with torch.no_grad():
                m_psi = psi(h, torch.from_numpy(acts.astype(np.float32)))[:, 0].numpy()
            for a, m in zip(acts, m_psi, strict=True):
                r = simulate(hf, pose, a, trace=True)
                rows.append((step, float(r.trace["s_edge"].max()), r.mass, float(m)))
    return np.array(rows)


def table(rows: np.ndarray) -> dict:
    """Per face and reach bin: share of the face's loadings and ψ's relative M error."""
    out = {}
    for face, mask in (("fresh", rows[:, 0] == 0), ("dug", rows[:, 0] > 0)):
        r = rows[mask]
        groups = {"all": _group(r, len(r))}
        idx = np.digitize(r[:, 1], REACH_BINS[1:-1])
        for b, name in enumerate(BIN_NAMES):
            groups[name] = _group(r[idx == b], len(r))
        out[face] = {"n": int(len(r)), "groups": groups}
    return out


def _group(q: np.ndarray, n: int) -> dict:
    """A group's share of ``n`` loadings, executed M (mean, sd) kg and ψ's relative M error."""
    if len(q) == 0:
        return {"share": 0.0, "m_mean": float("nan"), "m_sd": float("nan"), "psi_m": float("nan")}
    return {"share": len(q) / n, "m_mean": float(q[:, 2].mean()), "m_sd": float(q[:, 2].std()),
            "psi_m": float(np.abs(q[:, 3] - q[:, 2]).mean() / q[:, 2].mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--piles", type=int, default=30)
    ap.add_argument("--first", type=int, default=2_000_000, help="first pile seed")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.piles < 1:
        ap.error("--piles must be at least 1")
    res = table(loadings(range(args.first, args.first + args.piles)))
    print(f"{args.piles} piles (seeds {args.first}..{args.first + args.piles - 1}), "
          "the shipped ψ's relative error in M by the edge's reach")
    print("| face | reach past the dig point | share of the face's loadings | executed M | ψ: M |")
    print("| --- | --- | --- | --- | --- |")
    for face, r in res.items():
        for name, g in r["groups"].items():
            if g["share"] == 0.0:
                continue
            label = f"all ({r['n']:,})" if name == "all" else name
            print(f"| {face} | {label} | {g['share']:.0%} | {g['m_mean'] / 1e3:.1f} ± "
                  f"{g['m_sd'] / 1e3:.1f} t | {g['psi_m']:.1%} |")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
