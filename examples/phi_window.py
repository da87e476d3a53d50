"""Where a loading changes the pile, against Φ's window (docs/world-model.md, "Φ–ψ mass balance")

    python examples/phi_window.py [--piles 30] [--first 2000000] [--json F]

The world model's mass balance (models.mass_balance) makes Φ's window lose ψ's M / ρ.
That is exact only where all the soil the bucket takes, and all the spill it leaves,
lie inside the window. This draws loadings as ``wlplan dataset`` does (a chain of 30
random loadings per pile, 10 of its poses loaded with the dataset's 5 actions) on
``--piles`` piles nobody trained on (seeds from ``--first``), executes each in the
simulator, and measures, for Φ's 52×52 window over 5.2 m placed at several distances
along the heading (the shipped one 0.8 m behind the dig point to 4.4 m ahead) and for
one long window that holds every cut (10.4 m at 0.2 m, 3.0 m behind to 7.4 m ahead):

* what the balance would miss with an exact ψ: the relative error of the executed
  M / ρ against the volume the window actually loses (as the model card's "volume
  removed from the window" is measured);
* the share of the loading's height change (Σ|Δh| over the map) that lies outside the
  window: the part of the cut, the spill and the settling that a window of that
  placement cannot write back.

Fresh faces (the pile's first loading) and dug faces (any later one) apart. The
pile-wide loss equals M / ρ to float rounding (the simulator conserves soil; printed as a
check). One table on stdout, with ``--json F`` the same as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# (name, WindowSpec fields): Φ's size (SPEC: 52×52 over 5.2 m) at five placements, then
# one window long enough for every cut (the auto-dig stops the edge 6 m past the dig point)
WINDOWS = (
    ("0.8 m behind to 4.4 m ahead (shipped)", dict(n=52, side=5.2, back=0.8)),
    ("0.4 m behind to 4.8 m ahead", dict(n=52, side=5.2, back=0.4)),
    ("0.0 m behind to 5.2 m ahead", dict(n=52, side=5.2, back=0.0)),
    ("0.4 m ahead to 5.6 m ahead", dict(n=52, side=5.2, back=-0.4)),
    ("0.8 m ahead to 6.0 m ahead", dict(n=52, side=5.2, back=-0.8)),
    ("10.4 m at 0.2 m: 3.0 m behind to 7.4 m ahead", dict(n=52, side=10.4, back=3.0)),
)


def _pile(seed: int) -> list[tuple]:
    """Rows (step, M kg, map loss m³, per window: its loss m³ and the share of Σ|Δh|
    outside it) of one pile's dataset-like loadings."""
    from wlplan.models.dataset import random_poses
    from wlplan.models.window import WindowSpec, cutout

    specs = [WindowSpec(**w) for _, w in WINDOWS]
    rows = []
    for step, hf, pose, _acts, results in random_poses(seed, rng_seed=0, chain=30, poses=10,
                                                      actions=5):
        for r in results:
            after = r.heightfield
            dz = np.abs(after.z.astype(np.float64) - hf.z)
            per = []
            for spec in specs:
                loss = float((cutout(hf, pose, spec).astype(np.float64)
                              - cutout(after, pose, spec)).sum() * spec.cell**2)
                inside = _inside(hf, pose, spec)
                per.append((loss, float(dz[~inside].sum() / max(dz.sum(), 1e-12))))
            rows.append((step, r.mass, r.volume_before - r.volume_after, per))
    return rows


def _inside(hf, pose, spec) -> np.ndarray:
    """[ny, nx] bool: the map cells whose centres lie inside ``spec``'s window at ``pose``."""
    x, y = np.meshgrid(*hf.cell_centres())
    c, s = np.cos(pose[2]), np.sin(pose[2])
    u = (x - pose[0]) * c + (y - pose[1]) * s
    v = -(x - pose[0]) * s + (y - pose[1]) * c
    return (u >= -spec.back) & (u <= spec.side - spec.back) & (np.abs(v) <= spec.side / 2)


def table(rows: list[tuple]) -> dict:
    """Per face and window: n, the balance's error with an exact ψ, the mean share of
    Σ|Δh| outside the window; and the map's conservation check."""
    from wlplan.models.machine import SOIL_DENSITY
    from wlplan.models.training import relative_error

    step = np.array([r[0] for r in rows])
    m = np.array([r[1] for r in rows]) / SOIL_DENSITY  # m³ the bucket took
    map_loss = np.array([r[2] for r in rows])
    out = {"conservation_max_m3": float(np.abs(map_loss - m).max())}
    for face, mask in (("fresh", step == 0), ("dug", step > 0)):
        res = {"n": int(mask.sum())}
        for k, (name, _) in enumerate(WINDOWS):
            loss = np.array([r[3][k][0] for r in rows])[mask]
            outside = np.array([r[3][k][1] for r in rows])[mask]
            res[name] = {"balance_error": float(relative_error(m[mask], loss)),
                         "change_outside": float(outside.mean())}
        out[face] = res
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--piles", type=int, default=30)
    ap.add_argument("--first", type=int, default=2_000_000, help="first pile seed")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.piles < 1:
        ap.error("--piles must be at least 1")
    seeds = range(args.first, args.first + args.piles)
    with ProcessPoolExecutor(2) as ex:  # one core each
        rows = [row for pile in ex.map(_pile, seeds) for row in pile]
    res = table(rows)
    print(f"{args.piles} piles (seeds {seeds[0]}..{seeds[-1]}), {len(rows):,} loadings; "
          f"the map loses M / rho to {res['conservation_max_m3']:.1e} m3 at most")
    print("| Φ's window | fresh faces: the balance with an exact ψ misses | height change "
          "outside it | dug faces: the balance with an exact ψ misses | height change outside "
          "it |")
    print("| --- | --- | --- | --- | --- |")
    for name, _ in WINDOWS:
        f, d = res["fresh"][name], res["dug"][name]
        print(f"| {name} | {f['balance_error']:.1%} | {f['change_outside']:.1%} "
              f"| {d['balance_error']:.1%} | {d['change_outside']:.1%} |")
    print(f"(fresh faces: {res['fresh']['n']:,} loadings; dug faces: {res['dug']['n']:,})")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
