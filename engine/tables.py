"""Table 2 of the paper, from result records: load / V-turn / total M, T, W."""

from __future__ import annotations

from pathlib import Path


def table2_rows(rec) -> list[tuple]:
    """(label, kind, load M t, T s, W MJ, V-turn T s, W MJ, total T s, W MJ, objective)
    of a SearchRecord, predicted then executed."""
    rows = []
    for kind in ("predicted", "executed"):
        t = getattr(rec.totals, kind)
        vt = t.vturn1.T_s + t.vturn2.T_s
        vw = t.vturn1.W_J + t.vturn2.W_J
        rows.append((f"{rec.strategy} d={rec.depth}", kind, t.load.M_kg / 1e3, t.load.T_s,
                     t.load.W_J / 1e6, vt, vw / 1e6, t.total.T_s, t.total.W_J / 1e6,
                     getattr(rec.objective, kind)))
    return rows


def print_table2(records: list) -> None:
    print(f"{'search':<18} {'':9} {'load':>22} {'V-turns':>15} {'total':>15} {'Σ wᵀP':>8}")
    print(f"{'':<18} {'':9} {'M [t]':>7} {'T [s]':>7} {'W [MJ]':>6} {'T [s]':>7} {'W [MJ]':>7} "
          f"{'T [s]':>7} {'W [MJ]':>7} {'':>8}")
    for rec in records:
        if len(records) > 1:
            print(f"-- {rec.label or rec.pile}")
        for r in table2_rows(rec):
            print(f"{r[0]:<18} {r[1]:9} {r[2]:7.1f} {r[3]:7.0f} {r[4]:6.2f} {r[5]:7.0f} "
                  f"{r[6]:7.2f} {r[7]:7.0f} {r[8]:7.2f} {r[9]:8.2f}")


def print_job_summary(records: dict, out) -> None:
    """Table 2 of every search, then the job's prediction counts and wall-clock."""
    import json

    from wlplan.engine.records import JobSummary
    from wlplan.models.errors import InputError

    recs = list(records.values())
    print_table2(recs)
    req = sum(r.predictions.requested for r in recs)
    comp = sum(r.predictions.computed for r in recs)
    path = Path(out) / "job.json"
    try:
        run = JobSummary.from_json(json.loads(path.read_text()), path)
    except (OSError, ValueError, InputError):
        run = None
    if run is not None and run.reused_searches:
        now = run.computed_this_run.predictions if run.computed_this_run else 0
        print(f"{len(recs)} searches, {run.reused_searches} of them finished earlier and reused "
              f"from {out}; predictions requested {req}, computed {comp} (this run: {now}); "
              f"this run's job wall-clock {run.wall_clock_s:.1f} s")
        return
    wall = recs[0].wall_clock_s_job
    print(f"{len(recs)} searches; predictions requested {req}, computed {comp}; "
          f"job wall-clock {wall:.1f} s; results in {out}")
