"""``wlplan report``: a Markdown report with PNG figures, from result records alone.

Reads every ``results.json`` under a results folder (and ``job.json`` files for
wall-clock) and never recomputes anything. Sections follow the paper's §5:
Table 2, Figs. 3–6 and 9, plus predicted vs executed, open vs closed loop, the
weight sweep and the study's wall-clock.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from engine.tables import table2_rows

PAPER_MS_PER_PREDICTION = 73.5  # paper Table 1, i7-8700K + RTX 2070 SUPER
BASELINES = ("nominal", "max-loading", "greedy")
CONVERGENCE = 0.002  # a depth "has converged" within 0.2 % of the best mean objective


# what every record the report reads must hold (SPEC §5); checked before anything is drawn
_RECORD_KEYS = ("scenario", "strategy", "depth", "closed_loop", "cycles", "totals",
                "predictions")


def load_records(folder: Path) -> list[dict]:
    """Every results.json under ``folder``; InputError naming the first unreadable one."""
    from models.errors import InputError

    recs = []
    for p in sorted(Path(folder).rglob("results.json")):
        try:
            rec = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{p} is not readable JSON ({exc}); rerun its search or move "
                             "it aside") from None
        missing = [k for k in _RECORD_KEYS if not isinstance(rec, dict) or k not in rec]
        if missing:
            raise InputError(f"{p} is not a wlplan result (missing {', '.join(missing)})")
        rec["_dir"] = str(p.parent)
        recs.append(rec)
    return recs


def _is_default(rec) -> bool:
    return list(rec["scenario"]["weights"]) == [2.0, 1.0, 1.0]



def table2(recs: list[dict], horizon: int) -> tuple[str, dict]:
    """Markdown Table 2 (mean over piles, then per pile) and the numbers behind it."""
    groups = defaultdict(list)
    for r in recs:
        if len(r["cycles"]) == horizon and _is_default(r) and not r["closed_loop"]:
            if r["strategy"] in BASELINES or (r["strategy"] == "tree" and r["depth"] == 4):
                groups[(r["strategy"], r["depth"])].append(r)
    order = sorted(groups, key=lambda k: (("nominal", "max-loading", "greedy", "tree")
                                          .index(k[0]), k[1]))
    head = ("| strategy | | load M [t] | load T [s] | load W [MJ] | V-turn T [s] | "
            "V-turn W [MJ] | total T [s] | total W [MJ] | Σ wᵀP |\n" + "|---" * 10 + "|\n")
    lines, numbers = [head], {}
    for key in order:
        rows = np.array([[x for x in row[2:]] for r in groups[key] for row in table2_rows(r)])
        for j, kind in enumerate(("predicted", "executed")):
            mean = rows[j::2].mean(axis=0)
            numbers[(key[0], key[1], kind)] = mean
            lines.append(f"| {key[0]} d={key[1]} | {kind} | " + " | ".join(
                f"{v:.1f}" if i in (0,) else f"{v:.0f}" if i in (1, 3, 5) else f"{v:.2f}"
                for i, v in enumerate(mean)) + " |\n")
    n = len(next(iter(groups.values()))) if groups else 0
    text = (f"Mean over {n} pile(s), N = {horizon}, w = [2, 1, 1].\n\n" + "".join(lines))
    per_pile = ["\n| pile | strategy | executed load M [t] | total T [s] | total W [MJ] | "
                "Σ wᵀP executed | Σ wᵀP predicted |\n" + "|---" * 7 + "|\n"]
    for key in order:
        for r in sorted(groups[key], key=lambda r: r["pile"]):
            t = r["totals"]["executed"]
            per_pile.append(f"| {r['pile']} | {key[0]} d={key[1]} | {t['load']['M_kg'] / 1e3:.1f}"
                            f" | {t['total']['T_s']:.0f} | {t['total']['W_J'] / 1e6:.2f} | "
                            f"{r['objective']['executed']:.2f} | "
                            f"{r['objective']['predicted']:.2f} |\n")
    return text + "".join(per_pile), numbers


def depth_sweep(recs: list[dict]) -> dict[int, dict]:
    """{N: {d: (mean objective executed, predicted, requested, computed, n piles)}}."""
    out: dict[int, dict] = defaultdict(dict)
    groups = defaultdict(list)
    for r in recs:
        if r["strategy"] == "tree" and _is_default(r) and not r["closed_loop"]:
            groups[(len(r["cycles"]), r["depth"])].append(r)
    for (n, d), rs in sorted(groups.items()):
        out[n][d] = (np.mean([r["objective"]["executed"] for r in rs]),
                     np.mean([r["objective"]["predicted"] for r in rs]),
                     np.mean([r["predictions"]["requested"] for r in rs]),
                     np.mean([r["predictions"]["computed"] for r in rs]), len(rs))
    return out


def convergence_depth(sweep: dict[int, tuple], kind: int = 1) -> int | None:
    """Smallest d whose mean objective is within 0.2 % of the best over d (kind 1: predicted)."""
    if not sweep:
        return None
    best = min(v[kind] for v in sweep.values())
    return min(d for d, v in sweep.items() if v[kind] <= best * (1 + CONVERGENCE))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fig_depth(sweeps: dict, path: Path) -> None:
    """Left: Σ wᵀP against d, as % change from d = 1 (horizons differ 3× in scale, so raw
    sums would flatten every curve); right: predictions per search."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for n, sw in sorted(sweeps.items()):
        ds = sorted(sw)
        base = sw[ds[0]]
        a.plot(ds, [100 * (sw[d][0] / base[0] - 1) for d in ds], "o-", label=f"N={n} executed")
        a.plot(ds, [100 * (sw[d][1] / base[1] - 1) for d in ds], "x--", label=f"N={n} predicted")
        b.semilogy(ds, [sw[d][2] for d in ds], "o-", label=f"N={n} requested")
        comp = [(d, sw[d][3]) for d in ds if sw[d][3] > 0]  # 0: all charged to other searches
        if comp:
            b.semilogy(*zip(*comp, strict=True), "x--", label=f"N={n} computed")
    a.axhline(0, color="0.6", lw=0.8)
    a.set_xlabel("search depth d")
    a.set_ylabel(f"Σ wᵀP vs d = {min(min(sw) for sw in sweeps.values())} [%] (lower is better)")
    b.set_xlabel("search depth d")
    b.set_ylabel("predictions per search (mean over piles)")
    a.legend(fontsize=7)
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _fig_per_cycle(recs: list[dict], path: Path, horizon: int) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4), dpi=110)
    by_d = defaultdict(list)
    for r in recs:
        if r["strategy"] == "tree" and len(r["cycles"]) == horizon and _is_default(r) \
                and not r["closed_loop"]:
            by_d[r["depth"]].append([c.get("predictions_requested", 0) for c in r["cycles"]])
    cmap = plt.get_cmap("viridis")
    for i, d in enumerate(sorted(by_d)):
        ax.semilogy(np.arange(1, horizon + 1), np.mean(by_d[d], axis=0), "o-", ms=3,
                    color=cmap(i / max(len(by_d) - 1, 1)), label=f"d={d}")
    ax.set_xlabel("cycle n")
    ax.set_ylabel("requested predictions (mean over piles)")
    ax.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _pile_after(rec: dict, k: int, recs: list[dict] = ()):
    """The executed pile after k loadings, from the stored heightfields. For k = 0 any
    record of the same pile will do (they share the initial state)."""
    import zarr

    from models.heightfield import Heightfield

    p = Path(rec["_dir"]) / "piles.zarr"
    if not p.exists() and k == 0:
        same = [r for r in recs if r["pile"] == rec["pile"]
                and (Path(r["_dir"]) / "piles.zarr").exists()]
        p = Path(same[0]["_dir"]) / "piles.zarr" if same else p
    if not p.exists():
        return None
    arr = zarr.open_group(str(p), mode="r")["executed"]
    return Heightfield(np.asarray(arr[min(k, arr.shape[0] - 1)]), tuple(arr.attrs["origin"]),
                       arr.attrs["cell_m"])


def write_report(folder: Path, out: Path) -> Path:
    """Write ``out/report.md`` and its figures from the records under ``folder``."""
    from engine.plots import plot_dig_sequence, plot_pile, plot_subtasks
    from models.scenario import DIG_REGION, RECEIVER_POSE

    recs = load_records(folder)
    if not recs:
        from models.errors import InputError

        raise InputError(f"no results.json under {folder}")
    _job_summaries(folder)  # checked here, before any figure is written
    out = Path(out)
    fig = out / "figures"
    fig.mkdir(parents=True, exist_ok=True)
    horizons = sorted({len(r["cycles"]) for r in recs}, reverse=True)
    n_main = 15 if 15 in horizons else horizons[0]
    md = ["# Study report\n\n",
          f"Built by `wlplan report` from {len(recs)} result records under `{folder}`; "
          "nothing is recomputed. Executed = replayed in the reference simulator; "
          "predicted = what the world model expected.\n\n"]
    if (out / "discussion.md").exists():  # written by people, kept across regenerations
        md.append("What agrees with the paper and what does not, and why: "
                  "[discussion.md](discussion.md).\n\n")
    text, _ = table2(recs, n_main)
    md += ["## Table 2: baselines\n\n", text, "\n"]
    md += _figs_for_pile(recs, n_main, fig, plot_pile, plot_subtasks, plot_dig_sequence,
                         DIG_REGION, RECEIVER_POSE)
    sweeps = depth_sweep(recs)
    if sweeps:
        _fig_depth(sweeps, fig / "depth_sweep.png")
        md += ["## Performance and predictions against depth (Fig. 5)\n\n",
               "![depth](figures/depth_sweep.png)\n\n",
               "Requested and computed predictions are means per search. *Computed* counts "
               "what a search caused to be computed: an entry several searches of the job "
               "ask for is charged to the first, so shallow searches that share the "
               "baselines' and each other's entries show few.\n\n",
               "| N | d | Σ wᵀP executed | Σ wᵀP predicted | requested | computed | piles |\n",
               "|---|---|---|---|---|---|---|\n"]
        for n, sw in sorted(sweeps.items(), reverse=True):
            for d, v in sorted(sw.items()):
                md.append(f"| {n} | {d} | {v[0]:.3f} | {v[1]:.3f} | {v[2]:.0f} | {v[3]:.0f} | "
                          f"{v[4]} |\n")
            md.append(f"\nConvergence depth for N = {n} (smallest d within "
                      f"{CONVERGENCE:.1%} of the best mean objective): predicted "
                      f"{convergence_depth(sw, 1)}, executed {convergence_depth(sw, 0)}.\n\n")
        _fig_per_cycle(recs, fig / "predictions_per_cycle.png", n_main)
        md += ["## Predictions per cycle (Fig. 6)\n\n",
               "![per cycle](figures/predictions_per_cycle.png)\n\n"]
    md += _loops_and_predictions(recs)
    md += _weights(recs)
    md += _wall_clock(folder, recs)
    path = out / "report.md"
    path.write_text("".join(md))
    return path


def _figs_for_pile(recs, horizon, fig, plot_pile, plot_subtasks, plot_dig_sequence, region,
                   receiver) -> list[str]:
    md = []
    first = sorted({r["pile"] for r in recs})[0]
    picks = [r for r in recs if r["pile"] == first and len(r["cycles"]) == horizon
             and _is_default(r) and not r["closed_loop"]]
    base = [r for r in picks if r["strategy"] in BASELINES]
    if base:
        md.append(f"## Pile {first} after 5 loadings (Fig. 3) and per-cycle split (Fig. 4)\n\n")
        for r in sorted(base, key=lambda r: BASELINES.index(r["strategy"])):
            hf = _pile_after(r, 5)
            name = r["strategy"]
            if hf is not None:
                plot_pile(hf, fig / f"after5_{name}.png", region=region, receiver=receiver,
                          title=f"{first}: after 5 loadings, {name} (executed)")
                md.append(f"![{name} after 5](figures/after5_{name}.png)\n")
            plot_subtasks(r, fig / f"cycles_{name}.png")
            md.append(f"![{name} cycles](figures/cycles_{name}.png)\n\n")
    for d in (1, 4):
        tree = [r for r in picks if r["strategy"] in ("tree", "greedy") and r["depth"] == d
                and (r["strategy"] == "tree" or d == 1)]
        tree.sort(key=lambda r: r["strategy"] != "tree")
        if tree:
            hf = _pile_after(tree[0], 0, recs)
            if hf is not None:
                plot_dig_sequence(hf, tree[0], fig / f"dig_sequence_d{d}.png", region=region,
                                  receiver=receiver)
                md.append(f"### Dig sequence, d = {d} (Fig. 9)\n\n"
                          f"![d={d}](figures/dig_sequence_d{d}.png)\n\n")
    return md


def _loops_and_predictions(recs) -> list[str]:
    groups = defaultdict(list)
    for r in recs:
        if _is_default(r):
            groups[(len(r["cycles"]), r["strategy"], r["depth"], r["closed_loop"])].append(r)
    md = ["## Predicted vs executed, open vs closed loop\n\n",
          "| N | strategy | loop | Σ wᵀP predicted | Σ wᵀP executed | executed − predicted |"
          " executed M [t] | piles |\n", "|---|---|---|---|---|---|---|---|\n"]
    for (n, s, d, cl), rs in sorted(groups.items()):
        p = np.mean([r["objective"]["predicted"] for r in rs])
        e = np.mean([r["objective"]["executed"] for r in rs])
        m = np.mean([r["totals"]["executed"]["load"]["M_kg"] for r in rs]) / 1e3
        md.append(f"| {n} | {s} d={d} | {'closed' if cl else 'open'} | {p:.3f} | {e:.3f} | "
                  f"{e - p:+.3f} | {m:.1f} | {len(rs)} |\n")
    return md + ["\n"]


def _weights(recs) -> list[str]:
    # Compare like with like: searches that differ in w alone (same strategy, depth,
    # horizon and loop), for each such setting the job holds more than one w for.
    by_setting = defaultdict(lambda: defaultdict(list))
    for r in recs:
        setting = (r["strategy"], r["depth"], len(r["cycles"]), r["closed_loop"])
        by_setting[setting][tuple(r["scenario"]["weights"])].append(r)
    swept = {k: v for k, v in by_setting.items() if len(v) > 1}
    if not swept:
        return []
    md = ["## Weight sweep: what digging emerges\n\n",
          "Executed figures. w weighs P = [M0/M, T/T0, W/W0]: a larger w₂ penalises "
          "time, a larger w₃ energy.\n\n",
          "| search | w | piles | mean M per cycle [t] | mean load T [s] | mean V-turn T [s] | "
          "mean total W per cycle [MJ] | mean dig x [m] |\n", "|---|---|---|---|---|---|---|---|\n"]
    for (strategy, depth, n, closed), groups in sorted(swept.items()):
        name = f"{strategy} d={depth}, N={n}, {'closed' if closed else 'open'} loop"
        for w, rs in sorted(groups.items()):
            cyc = [c for r in rs for c in r["cycles"]]
            ex = [c["executed"] for c in cyc]
            md.append(
                f"| {name} | {list(w)} | {len(rs)} | "
                f"{np.mean([e['load']['M_kg'] for e in ex]) / 1e3:.2f} | "
                f"{np.mean([e['load']['T_s'] for e in ex]):.1f} | "
                f"{np.mean([e['vturn1']['T_s'] + e['vturn2']['T_s'] for e in ex]):.1f} | "
                f"{np.mean([sum(e[k]['W_J'] for k in e) for e in ex]) / 1e6:.3f} | "
                f"{np.mean([c['dig_pose']['x_m'] for c in cyc]):.2f} |\n")
    return md + ["\n"]


def _job_summaries(folder) -> list[dict]:
    """Every job.json under ``folder``; InputError naming the first unreadable one."""
    from models.errors import InputError

    jobs = []
    for p in sorted(Path(folder).rglob("job.json")):
        try:
            j = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{p} is not readable JSON ({exc})") from None
        if not isinstance(j, dict) or "wall_clock_s" not in j:
            raise InputError(f"{p} is not a wlplan job summary (no wall_clock_s)")
        jobs.append(j)
    return jobs


def _wall_clock(folder, recs) -> list[str]:
    jobs = _job_summaries(folder)
    # a rerun that reused finished searches keeps the runs that computed them
    runs = [r for j in jobs for r in (*j.get("previous_runs", []), j)]
    # a run that reused every search computed nothing and started no workers: count it
    # apart, so the wall-clock and the worker count are those of the runs that computed
    idle = [r for r in runs if r.get("reused_searches", 0) >= len(r.get("searches", [None]))]
    busy = [r for r in runs if r not in idle] or runs
    wall = sum(r.get("total_wall_clock_s", r["wall_clock_s"]) for r in busy)
    req = sum(r["predictions"]["requested"] for r in recs)
    comp = sum(r["predictions"]["computed"] for r in recs)
    paper = req * PAPER_MS_PER_PREDICTION / 1e3
    machines = {json.dumps(r["machine"], sort_keys=True) for r in busy if "machine" in r}
    where = "; ".join(
        f"{m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, Python {m['python']}"
        for m in map(json.loads, sorted(machines))) or "not recorded"
    workers = sorted({len(r.get("workers", [])) for r in busy})
    reruns = "" if not idle or busy is runs else (
        f" {len(idle)} later run(s) reused every search and computed nothing "
        f"({sum(r.get('total_wall_clock_s', r['wall_clock_s']) for r in idle):.1f} s).")
    return ["## Wall-clock\n\n",
            f"Machine: {where}; Ray workers: {', '.join(map(str, workers))}.\n\n"
            f"Wall-clock of the job(s), start to results written (sum over the {len(busy)} "
            f"run(s) of {len(jobs)} job(s) that computed): "
            f"{wall:.1f} s for {req} "
            f"requested predictions ({comp} computed). At the paper's {PAPER_MS_PER_PREDICTION} "
            f"ms per prediction, serial, the same requests would take {paper:.0f} s "
            f"({paper / 3600:.1f} h).{reruns}\n" if math.isfinite(wall) else ""]
