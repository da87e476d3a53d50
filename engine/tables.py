"""Table 2 of the paper, from result records: load / V-turn / total M, T, W."""

from __future__ import annotations

import json
from pathlib import Path


def table2_rows(rec: dict) -> list[tuple]:
    """(label, kind, load M t, T s, W MJ, V-turn T s, W MJ, total T s, W MJ, objective)."""
    rows = []
    for kind in ("predicted", "executed"):
        t = rec["totals"][kind]
        vt = t["vturn1"]["T_s"] + t["vturn2"]["T_s"]
        vw = t["vturn1"]["W_J"] + t["vturn2"]["W_J"]
        rows.append((f"{rec['strategy']} d={rec['depth']}", kind, t["load"]["M_kg"] / 1e3,
                     t["load"]["T_s"], t["load"]["W_J"] / 1e6, vt, vw / 1e6, t["total"]["T_s"],
                     t["total"]["W_J"] / 1e6, rec["objective"][kind]))
    return rows


def print_table2(records: list[dict]) -> None:
    print(f"{'search':<18} {'':9} {'load':>22} {'V-turns':>15} {'total':>15} {'Σ wᵀP':>8}")
    print(f"{'':<18} {'':9} {'M [t]':>7} {'T [s]':>7} {'W [MJ]':>6} {'T [s]':>7} {'W [MJ]':>7} "
          f"{'T [s]':>7} {'W [MJ]':>7} {'':>8}")
    for rec in records:
        if len(records) > 1:
            print(f"-- {rec.get('label', rec['pile'])}")
        for r in table2_rows(rec):
            print(f"{r[0]:<18} {r[1]:9} {r[2]:7.1f} {r[3]:7.0f} {r[4]:6.2f} {r[5]:7.0f} "
                  f"{r[6]:7.2f} {r[7]:7.0f} {r[8]:7.2f} {r[9]:8.2f}")


def print_job_summary(records: dict, out) -> None:
    """Table 2 of every search, then the job's prediction counts and wall-clock."""
    recs = list(records.values())
    print_table2(recs)
    req = sum(r["predictions"]["requested"] for r in recs)
    comp = sum(r["predictions"]["computed"] for r in recs)
    try:
        run = json.loads((Path(out) / "job.json").read_text())
    except (OSError, ValueError):
        run = {}
    reused = run.get("reused_searches", 0)
    if reused:
        now = run.get("computed_this_run", {}).get("predictions", 0)
        print(f"{len(recs)} searches, {reused} of them finished earlier and reused from {out}; "
              f"predictions requested {req}, computed {comp} (this run: {now}); "
              f"this run's job wall-clock {run.get('wall_clock_s', 0.0):.1f} s")
        return
    wall = recs[0]["wall_clock_s_job"]
    print(f"{len(recs)} searches; predictions requested {req}, computed {comp}; "
          f"job wall-clock {wall:.1f} s; results in {out}")
