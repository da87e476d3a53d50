"""How close can *any* look-up table come to the direct V-turn model? (docs/vturn.md)

The table is asked to match the direct model within 3 % (max) at ≥ 200 random
poses. This script measures how far that is possible with tables better than the
shipped one, and why the rest is out of reach of interpolation:

1. *The direct model's own search.* ``shipped`` is the direct model as shipped
   (per heading sector: a 5 × 5 scan of the box, one Powell run). ``thorough``
   scans 15 × 15 × 5 (box × heading) per sector and runs Powell from the 8 best
   scan points. The script counts how often the shipped search misses the
   optimum that the thorough one finds.
2. *Two look-ups* on a table of every branch's switch-back pose (box frame) at
   the default grid's nodes, each against the direct model with the same search:
   ``interpolated`` ranks branches by their interpolated objective (the shipped
   table's rule); ``exact`` evaluates the true objective at the query for every
   stored switch-back of the cell's corners and at each branch's interpolated one,
   and takes the lowest. Both turn the chosen switch-back into exact leg lengths
   and integrate the legs directly, so no leg-table error enters.

    python examples/vturn_ceiling.py --poses 1000 --seed 5      # ~5 min on 2 cores
    python examples/vturn_ceiling.py --quick                    # tiny grid, seconds

Output: a table on stdout, and with ``--json F`` the numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wlplan.models import vturn as V  # noqa: E402
from wlplan.models.jit import jit  # noqa: E402
from wlplan.models.scenario import RECEIVER_POSE  # noqa: E402
from wlplan.models.vturn import optimiser, paths  # noqa: E402
from wlplan.models.vturn_table import DEFAULT_GRID, TableGrid  # noqa: E402

from benchmarks.bench_vturn import random_queries  # noqa: E402  (the benchmark's poses)

# (scan along the box's reverse axis, across it, over the sector's headings; Powell starts)
SEARCHES = {"shipped": (5, 5, 1, 1), "thorough": (15, 15, 5, 8)}
LOOKUPS = ("interpolated", "exact")
LIMIT = 0.03  # the table's goal: max relative error


@jit
def _sector_minima_multi(coef, prm, base, sectors, scan_a, scan_b, scan_p, starts, xtol,
                         ftol, maxfev):
    """[sectors, 4]: (objective, a m, b m, φ rad) per sector, as the shipped search
    (``models.vturn.optimiser.sector_minima``) but scanning headings too and running
    Powell from the ``starts`` best scan points.

    With (5, 5, 1, 1) it is the shipped search step for step (the first best start).
    """
    out = np.empty((sectors, 4))
    prm[13] = math.pi / sectors
    n = scan_a * scan_b * scan_p
    fs, us = np.empty(n), np.empty((n, 3))
    for k in range(sectors):
        prm[12] = base - math.pi + (2 * k + 1) * math.pi / sectors
        m = 0
        for i in range(scan_a):
            for j in range(scan_b):
                for q in range(scan_p):
                    ua = math.asin(2.0 * (i + 0.5) / scan_a - 1.0)
                    ub = math.asin(2.0 * (j + 0.5) / scan_b - 1.0)
                    up = math.asin(2.0 * (q + 0.5) / scan_p - 1.0) if scan_p > 1 else 0.0
                    fs[m] = optimiser._objective(coef, prm, ua, ub, up)
                    us[m, 0], us[m, 1], us[m, 2] = ua, ub, up
                    m += 1
        order = np.argsort(fs, kind="mergesort")  # stable: the first best scan point first
        best, bx = math.inf, np.zeros(3)
        for s in range(min(starts, n)):
            x, f, _ = optimiser._powell(coef, prm, us[order[s]].copy(), xtol, ftol, maxfev)
            if f < best:
                best, bx = f, x
        out[k, 0] = best
        out[k, 1] = prm[10] + prm[11] * math.sin(bx[0])
        out[k, 2] = prm[11] * math.sin(bx[1])
        out[k, 3] = prm[12] + prm[13] * math.sin(bx[2])
    return out


P = V.DEFAULT_PARAMS
DUMP = V.dump_machine_pose(RECEIVER_POSE, P)


def _legs_of(pose) -> list[tuple]:
    """(start, end, mags) of V-turn-1 and V-turn-2 for a dig pose [3]."""
    pose = np.asarray(pose, dtype=float)
    return [(DUMP, pose, (P.mag_dump, P.mag_v1, P.mag_dig)),
            (pose, DUMP, (P.mag_dig, P.mag_v2, P.mag_dump))]


def branches(pose, search: str) -> np.ndarray:
    """[2, sectors, 4]: (objective, a m, b m, φ − reverse axis rad) per V-turn and branch."""
    out = []
    for start, end, mags in _legs_of(pose):
        coef, prm, base = paths._search_arrays(start, end, mags, P)
        r = _sector_minima_multi(coef, prm, base, P.sectors, *SEARCHES[search], P.xtol,
                                 P.ftol, P.maxfev)
        r[:, 3] -= base
        out.append(r)
    return np.stack(out)


def objective_at(start, end, mags, abp) -> float:
    """The exact objective (with the heading-cone penalty) at switch-back abp = (a, b, φ rel)."""
    coef, prm, base = paths._search_arrays(start, end, mags, P)
    prm[12], prm[13] = base + abp[2], 0.0
    u0 = math.asin(min(max((abp[0] - prm[10]) / prm[11], -1.0), 1.0))
    u1 = math.asin(min(max(abp[1] / prm[11], -1.0), 1.0))
    return float(optimiser._objective(coef, prm, u0, u1, 0.0))


def time_work(start, end, mags, abp, mass: float, approach: bool) -> tuple[float, float]:
    """(s, J) of the V-turn through switch-back abp, legs integrated directly."""
    o, e_rev, e_lat = paths._box_frame(np.asarray(start, dtype=float))
    base = math.atan2(e_rev[1], e_rev[0])
    xy = o + abp[0] * e_rev + abp[1] * e_lat
    switch = np.array([xy[0], xy[1], math.remainder(base + abp[2], 2 * math.pi)])
    lengths = paths._arc_lengths(paths._leg_controls(start, switch, end, mags), P.n_length)
    (t0, w0), (t1, w1) = (V.leg_time_work(L, mass, approach=approach and i == 1, p=P)
                          for i, L in enumerate(lengths))
    return t0 + t1, w0 + w1


def _cell(axes, q) -> list[tuple[tuple, float]]:
    """The 8 corners (node index, multilinear weight) of the cell holding q [3]."""
    idx, frac = [], []
    for ax, v in zip(axes, q, strict=True):
        i = int(min(max(np.searchsorted(ax, v) - 1, 0), len(ax) - 2))
        idx.append(i)
        frac.append((v - ax[i]) / (ax[i + 1] - ax[i]))
    out = []
    for c in range(8):
        bits = [(c >> d) & 1 for d in range(3)]
        w = np.prod([frac[d] if bits[d] else 1 - frac[d] for d in range(3)])
        out.append((tuple(idx[d] + bits[d] for d in range(3)), float(w)))
    return out


def look_up(nodes: np.ndarray, axes, pose, v: int, rule: str) -> np.ndarray:
    """Switch-back (a, b, φ rel) [3] that look-up ``rule`` takes for V-turn v at pose."""
    start, end, mags = _legs_of(pose)[v]
    corners = _cell(axes, pose)
    w = np.array([c[1] for c in corners])
    cands = []  # (rank value, switch-back)
    for k in range(nodes.shape[-2]):
        vals = np.array([nodes[c][v, k] for c, _ in corners])  # [8, 4]
        best = np.array([nodes[c][v, :, 0].min() for c, _ in corners])
        stored = vals[:, 0] <= 2.0 * best  # the shipped table's BRANCH_PRUNE
        whole = (stored | (w < 1e-9)).all()
        abp = (w[:, None] * vals[:, 1:]).sum(0)
        if rule == "interpolated":
            if whole:
                cands.append(((w * np.where(stored, vals[:, 0], 0.0)).sum(), abp))
            continue
        if whole:
            cands.append((objective_at(start, end, mags, abp), abp))
        cands += [(objective_at(start, end, mags, vals[j, 1:]), vals[j, 1:])
                  for j in np.flatnonzero(stored)]
    return min(cands, key=lambda c: c[0])[1]


def _query(job) -> dict:
    """Relative errors [2 rules][4] (t1, w1, t2, w2) and best objectives for one query."""
    pose, mass, search, nodes, axes = job
    direct = branches(pose, search)
    out = {"objective": direct[:, :, 0].min(1).tolist()}
    ref = []
    for v, (start, end, mags) in enumerate(_legs_of(pose)):
        k = int(np.argmin(direct[v, :, 0]))
        ref += time_work(start, end, mags, direct[v, k, 1:], mass if v else 0.0, v == 0)
    for rule in LOOKUPS:
        got = []
        for v, (start, end, mags) in enumerate(_legs_of(pose)):
            abp = look_up(nodes, axes, pose, v, rule)
            got += time_work(start, end, mags, abp, mass if v else 0.0, v == 0)
        out[rule] = (np.abs(np.subtract(got, ref)) / np.abs(ref)).tolist()
    return out


def _summary(err: np.ndarray, x: np.ndarray) -> dict:
    miss = (err > LIMIT).any(1)
    return {"median_pct": (100 * np.median(err, 0)).round(3).tolist(),
            "max_pct": (100 * err.max(0)).round(2).tolist(),
            "poses_over": int(miss.sum()), "poses_over_x_ge_0": int((miss & (x >= 0)).sum()),
            "poses_x_ge_0": int((x >= 0).sum()), "share_over": float(miss.mean()),
            # chance that a sample of 200 such poses has none over the limit
            "p_clean_200": float((1.0 - miss.mean()) ** 200)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--quick", action="store_true", help="a tiny grid and 6 poses (a smoke test)")
    ap.add_argument("--json", type=Path, help="write the numbers to this file")
    args = ap.parse_args(argv)
    grid = DEFAULT_GRID
    if args.quick:
        grid = TableGrid(x=(-1.0, 0.0, 1.0), y=(1.0, 2.0), theta=tuple(np.radians([80, 90, 100])),
                         mass=(0.0, 4000.0))
        args.poses = 6
    axes = [np.asarray(grid.x), np.asarray(grid.y), np.asarray(grid.theta)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    poses, masses = random_queries(grid, args.poses, args.seed)
    report = {"poses": args.poses, "seed": args.seed, "grid_nodes": len(mesh), "searches": {}}
    best = {}
    with ProcessPoolExecutor(args.workers) as ex:
        for search in SEARCHES:
            nodes = np.stack(list(ex.map(partial(branches, search=search), mesh, chunksize=16)))
            nodes = nodes.reshape(*(len(a) for a in axes), *nodes.shape[1:])
            jobs = [(p, m, search, nodes, axes) for p, m in zip(poses, masses, strict=True)]
            res = list(ex.map(_query, jobs, chunksize=max(1, len(jobs) // (8 * args.workers))))
            best[search] = np.array([r["objective"] for r in res])  # [n, 2]
            report["searches"][search] = {
                rule: _summary(np.array([r[rule] for r in res]), poses[:, 0]) for rule in LOOKUPS}
    gap = (best["shipped"] - best["thorough"]) / best["thorough"]
    report["shipped_search_gap"] = {
        "vturns": int(gap.size), "over_0.1pct": int((gap > 1e-3).sum()),
        "over_1pct": int((gap > 1e-2).sum()), "max_pct": round(float(100 * gap.max()), 2)}

    print(f"{args.poses} random poses (seed {args.seed}), table nodes {len(mesh)}; "
          f"error of the table against the direct model with the same search, %")
    print(f"{'search':>9} {'look-up':>13} {'median t1 w1 t2 w2':>28} {'max t1 w1 t2 w2':>28} "
          f"{'poses > 3 %':>12} {'x >= 0':>7} {'P(200 clean)':>13}")
    for search, rules in report["searches"].items():
        for rule, s in rules.items():
            med = " ".join(f"{v:6.3f}" for v in s["median_pct"])
            mx = " ".join(f"{v:6.2f}" for v in s["max_pct"])
            print(f"{search:>9} {rule:>13} {med:>28} {mx:>28} {s['poses_over']:>12} "
                  f"{s['poses_over_x_ge_0']:>7} {s['p_clean_200']:>13.3f}")
    g = report["shipped_search_gap"]
    print(f"shipped search vs thorough, best objective per V-turn: {g['over_0.1pct']} of "
          f"{g['vturns']} over 0.1 % higher, {g['over_1pct']} over 1 %, max {g['max_pct']} %")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
