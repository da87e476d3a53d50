"""``wlplan report``: a Markdown report with PNG figures, from result records alone.

Reads every ``results.json`` under a results folder (and ``job.json`` files for
wall-clock) and never recomputes anything. Sections follow the paper's §5:
Table 2, Figs. 3–6 and 9, plus predicted vs executed, open vs closed loop, the
weight sweep and the study's wall-clock.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
from wlplan.engine.paired import pair_up, paired_gain
from wlplan.engine.search import STRATEGIES
from wlplan.engine.settings import TREE_DEPTH
from wlplan.engine.tables import table2_rows
from wlplan.models.atomic import write_text
from wlplan.models.scenario import HORIZON, WEIGHTS

log = logging.getLogger(__name__)

PAPER_MS_PER_PREDICTION = 73.5  # paper Table 1, i7-8700K + RTX 2070 SUPER
BASELINES = ("nominal", "max-loading", "greedy")
CONVERGENCE = 0.002  # a depth "has converged" within 0.2 % of the best mean objective


def load_records(folder: Path) -> list:
    """Every results.json under ``folder`` as a SearchRecord; InputError naming the first
    one that is not a record, and where in it."""
    from wlplan.engine.records import SearchRecord

    return [SearchRecord.read(p) for p in sorted(Path(folder).rglob("results.json"))]


def _search_identity(rec):
    """The search a record is the result of: its key, or for a record written without one
    (``wlplan plan``) everything the search depends on."""
    if rec.search_key:
        return rec.search_key
    sc = rec.scenario
    return (str(rec.pile), rec.strategy, rec.depth, len(rec.cycles), rec.closed_loop,
            sc.weights, rec.world_model, sc.receiver, sc.region)


def dedupe(recs: list) -> tuple[list, int]:
    """The records with each search once (a job folder copied under the results folder
    would otherwise weigh its searches twice), and how many copies were dropped."""
    seen, kept = set(), []
    for r in recs:
        if (k := _search_identity(r)) not in seen:
            seen.add(k)
            kept.append(r)
    if len(kept) < len(recs):
        log.warning("%d duplicate result record(s) dropped (same search found twice)",
                    len(recs) - len(kept))
    return kept, len(recs) - len(kept)


def _seed(pile) -> int | None:
    """The reference seed of a pile label (``3`` or ``"seed-3"``), None for other piles."""
    if isinstance(pile, int):
        return pile
    m = re.fullmatch(r"seed-(\d+)", str(pile))
    return int(m.group(1)) if m else None


def _pile_order(pile):
    seed = _seed(pile)  # reference piles in seed order, then other labels by name
    return (0, seed, "") if seed is not None else (1, 0, str(pile))


def _is_default(rec) -> bool:
    return rec.scenario.weights == WEIGHTS


def _row(label: str, values) -> str:
    return f"| {label} | " + " | ".join(
        f"{v:.1f}" if i == 0 else f"{v:.0f}" if i in (1, 3, 5) else f"{v:.2f}"
        for i, v in enumerate(values))


def table2(recs: list, horizon: int) -> tuple[str, dict]:
    """Markdown Table 2 (mean over piles, then per pile, predicted and executed) and the
    mean numbers behind it: {(strategy, depth, kind): 9 values as table2_rows gives}."""
    groups = defaultdict(list)
    for r in recs:
        if len(r.cycles) == horizon and _is_default(r) and not r.closed_loop:
            if r.strategy in BASELINES or (r.strategy == "tree" and r.depth == TREE_DEPTH):
                groups[(r.strategy, r.depth)].append(r)
    if not any(s in BASELINES for s, _ in groups):
        return (f"No open-loop baseline record ({', '.join(BASELINES)}) with w = [2, 1, 1] "
                f"at N = {horizon}, so Table 2 is not drawn.\n", {})
    order = sorted(groups, key=lambda k: (STRATEGIES.index(k[0]), k[1]))
    cols = ("load M [t] | load T [s] | load W [MJ] | V-turn T [s] | V-turn W [MJ] | "
            "total T [s] | total W [MJ] | Σ wᵀP |")
    lines, numbers = [f"| strategy | | {cols} piles |\n" + "|---" * 11 + "|\n"], {}
    per_pile = [f"\n| pile | strategy | | {cols}\n" + "|---" * 11 + "|\n"]
    for key in order:
        rs = sorted(groups[key], key=lambda r: _pile_order(r.pile))
        rows = np.array([row[2:] for r in rs for row in table2_rows(r)])
        for j, kind in enumerate(("predicted", "executed")):
            numbers[(key[0], key[1], kind)] = mean = rows[j::2].mean(axis=0)
            lines.append(_row(f"{key[0]} d={key[1]} | {kind}", mean) + f" | {len(rs)} |\n")
        per_pile += [_row(f"{r.pile} | {row[0]} | {row[1]}", row[2:]) + " |\n"
                     for r in rs for row in table2_rows(r)]
    sets = {tuple(sorted(str(r.pile) for r in g)) for g in groups.values()}
    n = len(next(iter(sets)))
    over = (f"Mean over {n} pile{'s' if n != 1 else ''}" if len(sets) == 1 else
            "Rows are means over different piles (see the piles column; the per-pile "
            "table below names them)")
    return f"{over}, N = {horizon}, w = [2, 1, 1].\n\n" + "".join(lines + per_pile), numbers


def pile_sets(recs: list) -> dict[str, set]:
    """The piles of the records in sets of ten seeds (0–9, 10–19, ...), others apart."""
    sets: dict[str, set] = defaultdict(set)
    for r in recs:
        if (seed := _seed(r.pile)) is not None:
            k = seed // 10
            sets[f"seeds {10 * k}–{10 * k + 9}"].add(r.pile)
        else:
            sets["other piles"].add(r.pile)
    return dict(sorted(sets.items(), key=lambda kv: _pile_order(min(kv[1], key=_pile_order))))


def objectives(recs: list, strategy: str, depth: int, horizon: int, *, closed: bool = False,
               kind: str = "executed") -> dict:
    """{pile: Σ wᵀP} of the searches with w = [2, 1, 1] of this setting (tree d = 1 stands in
    for greedy where the job ran no greedy baseline at that horizon)."""
    def pick(s, d):
        return {r.pile: getattr(r.objective, kind) for r in recs
                if r.strategy == s and r.depth == d and len(r.cycles) == horizon
                and r.closed_loop == closed and _is_default(r)}

    got = pick(strategy, depth)
    if not got and strategy == "greedy":
        got = pick("tree", 1)
    return got


COMPARISONS = (  # (label, X, Y, horizon): the gain of X over Y
    ("greedy over nominal", ("greedy", 1), ("nominal", 1), 15),
    ("max-loading over greedy", ("max-loading", 1), ("greedy", 1), 15),
    ("tree d=4 over greedy", ("tree", 4), ("greedy", 1), 15),
    ("tree d=4 over greedy", ("tree", 4), ("greedy", 1), 10),
    ("tree d=4 over greedy", ("tree", 4), ("greedy", 1), 5),
)


def paired_section(recs: list) -> list[str]:
    """Markdown: the paired gains (executed and predicted, 95 % CI, wins) per pile set."""
    sets = pile_sets(recs)
    if len(sets) > 1:
        sets["all piles"] = set().union(*sets.values())
    rows = [(label, x, y, n, False) for label, x, y, n in COMPARISONS]
    for s in (*BASELINES, "tree"):
        d = TREE_DEPTH if s == "tree" else 1
        rows.append((f"{s} d={d}: closed over open loop", (s, d), (s, d), HORIZON, True))
    md = ["## Paired comparisons\n\n",
          "Gain of X over Y in Σ wᵀP, pile by pile ((Y − X) / Y; positive: X better), mean "
          "over the piles with its 95 % confidence interval (paired t, n − 1 degrees of "
          "freedom), and the piles each side wins. Executed = replayed in the reference "
          "simulator; predicted = the world model's. w = [2, 1, 1].\n\n",
          "| comparison | N | piles | executed gain [95 % CI] | X / Y wins | "
          "predicted gain [95 % CI] | X / Y wins |\n", "|---|---|---|---|---|---|---|\n"]
    for name, members in sets.items():
        sub = [r for r in recs if r.pile in members]
        for label, (xs, xd), (ys, yd), n, loop in rows:
            ex, pr = (paired_gain(*pair_up(
                objectives(sub, xs, xd, n, closed=loop, kind=kind),
                objectives(sub, ys, yd, n, closed=False, kind=kind)))
                for kind in ("executed", "predicted"))
            if ex.n == 0:
                continue
            md.append(f"| {label} | {n} | {name} ({ex.n}) | {ex.text()} | {ex.x_wins} / "
                      f"{ex.y_wins} | {pr.text()} | {pr.x_wins} / {pr.y_wins} |\n")
    return md + ["\n"]


def depth_gains(recs: list, horizon: int, kind: str = "executed") -> dict:
    """{d: Paired gain of depth d over d = 1} for the tree searches at this horizon."""
    base = objectives(recs, "tree", 1, horizon, kind=kind)
    depths = sorted({r.depth for r in recs if r.strategy == "tree" and len(r.cycles) == horizon
                     and not r.closed_loop and _is_default(r)})
    return {d: paired_gain(*pair_up(objectives(recs, "tree", d, horizon, kind=kind), base))
            for d in depths}


def saturation_depth(recs: list, horizon: int, kind: str = "executed") -> int | None:
    """Smallest d whose objective is not significantly worse than the best depth's (the
    paired interval of the best depth's gain over it includes zero): where the gain
    stops growing."""
    gains = depth_gains(recs, horizon, kind)
    if not gains:
        return None
    best = max(gains, key=lambda d: gains[d].mean if gains[d].n else -math.inf)
    top = objectives(recs, "tree", best, horizon, kind=kind)
    for d in sorted(gains):
        g = paired_gain(*pair_up(top, objectives(recs, "tree", d, horizon, kind=kind)))
        if d == best or not (g.n and g.low > 0):
            return d
    return best


def depth_sweep(recs: list) -> dict[int, dict]:
    """{N: {d: (mean objective executed, predicted, requested, computed, n piles)}}."""
    out: dict[int, dict] = defaultdict(dict)
    groups = defaultdict(list)
    for r in recs:
        if r.strategy == "tree" and _is_default(r) and not r.closed_loop:
            groups[(len(r.cycles), r.depth)].append(r)
    for (n, d), rs in sorted(groups.items()):
        out[n][d] = (np.mean([r.objective.executed for r in rs]),
                     np.mean([r.objective.predicted for r in rs]),
                     np.mean([r.predictions.requested for r in rs]),
                     np.mean([r.predictions.computed for r in rs]), len(rs))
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


def _fig_depth(recs: list, sweeps: dict, path: Path) -> None:
    """Per horizon: the paired gain of each depth over d = 1 (mean over piles, 95 % band),
    executed and predicted; last panel: predictions per search."""
    plt = _plt()
    hs = sorted(sweeps, reverse=True)
    fig, axes = plt.subplots(1, len(hs) + 1, figsize=(4.2 * (len(hs) + 1), 3.8), dpi=110)
    for ax, n in zip(axes, hs, strict=False):
        for kind, style, color in (("executed", "o-", "C0"), ("predicted", "x--", "C1")):
            g = depth_gains(recs, n, kind)
            ds = [d for d in sorted(g) if g[d].n]
            mean = np.array([100 * g[d].mean for d in ds])
            low = np.array([100 * g[d].low for d in ds])
            high = np.array([100 * g[d].high for d in ds])
            ax.plot(ds, mean, style, color=color, ms=4, label=kind)
            ok = ~np.isnan(low)
            ax.fill_between(np.array(ds)[ok], low[ok], high[ok], color=color, alpha=0.2)
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set(xlabel="search depth d", title=f"N = {n}",
               ylabel="gain over d = 1 in Σ wᵀP [%] (95 % band)")
        ax.legend(fontsize=7)
    b = axes[-1]
    for n in hs:
        sw = sweeps[n]
        ds = sorted(sw)
        b.semilogy(ds, [sw[d][2] for d in ds], "o-", ms=3, label=f"N={n} requested")
        comp = [(d, sw[d][3]) for d in ds if sw[d][3] > 0]  # 0: all charged to other searches
        if comp:
            b.semilogy(*zip(*comp, strict=True), "x--", ms=3, label=f"N={n} computed")
    b.set(xlabel="search depth d", ylabel="predictions per search (mean over piles)")
    b.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _fig_per_cycle(recs: list, path: Path, horizon: int) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4), dpi=110)
    by_d = defaultdict(list)
    for r in recs:
        if r.strategy == "tree" and len(r.cycles) == horizon and _is_default(r) \
                and not r.closed_loop:
            by_d[r.depth].append([c.predictions_requested for c in r.cycles])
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


def _pile_after(rec, k: int, recs: list = (), kind: str = "executed"):
    """(the ``kind`` pile after min(k, N) loadings, that count) from the stored heightfields,
    or None without them. For k = 0 any record of the same pile will do (they share the
    initial state)."""
    import zarr
    from wlplan.models.heightfield import Heightfield

    p = rec.source.parent / "piles.zarr"
    if not p.exists() and k == 0:
        same = [r for r in recs if r.pile == rec.pile
                and (r.source.parent / "piles.zarr").exists()]
        p = same[0].source.parent / "piles.zarr" if same else p
    if not p.exists():
        return None
    arr = zarr.open_group(str(p), mode="r")[kind]
    k = min(k, arr.shape[0] - 1)
    return Heightfield(np.asarray(arr[k]), tuple(arr.attrs["origin"]), arr.attrs["cell_m"]), k


def _overlay(rec):
    """(dig region, receiver pose (x m, y m, θ rad)) the record ran with."""
    sc = rec.scenario
    return sc.region, sc.receiver.rad()


def write_report(folder: Path, out: Path) -> Path:
    """Write ``out/report.md`` and its figures from the records under ``folder``.

    Everything is checked before anything is written; figures/*.png this run did not
    write (left by an earlier report) are removed once it has succeeded."""
    from wlplan.models.errors import InputError

    recs, dropped = dedupe(load_records(folder))
    if not recs:
        raise InputError(f"no results.json under {folder}")
    jobs = _job_summaries(folder)
    floor = _read_floor(folder)
    out = Path(out)
    try:
        md = _build(folder, out, recs, dropped, jobs, floor)
    except InputError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        # the typed reading above refuses malformed records; whatever still fails names the
        # folder
        raise InputError(f"{folder}: a record does not have the form the report reads "
                         f"({type(exc).__name__}: {exc})") from None
    path = out / "report.md"
    write_text(path, "".join(md))
    # every figure a run writes is linked from its report: the links name what it wrote
    written = set(re.findall(r"\(figures/([^)/]+\.png)\)", "".join(md)))
    for png in (out / "figures").glob("*.png"):
        if png.name not in written:
            png.unlink()
    return path


def _build(folder, out: Path, recs, dropped: int, jobs, floor: dict | None) -> list[str]:
    fig = out / "figures"
    fig.mkdir(parents=True, exist_ok=True)
    horizons = sorted({len(r.cycles) for r in recs}, reverse=True)
    n_main = HORIZON if HORIZON in horizons else horizons[0]
    dup = (f" {dropped} duplicate record(s) of the same search (found more than once under "
           "the folder) were dropped." if dropped else "")
    md = ["# Study report\n\n",
          f"Built by `wlplan report` from {len(recs)} result records under `{folder}`; "
          "nothing is recomputed. Executed = replayed in the reference simulator; "
          f"predicted = what the world model expected.{dup}\n\n"]
    if (out / "discussion.md").exists():  # written by people, kept across regenerations
        md.append("What agrees with the paper and what does not, and why: "
                  "[discussion.md](discussion.md).\n\n")
    sets = pile_sets(recs)
    for name, members in sets.items():
        text, _ = table2([r for r in recs if r.pile in members], n_main)
        title = f" ({name})" if len(sets) > 1 else ""
        md += [f"## Table 2: baselines{title}\n\n", text, "\n"]
    md += _figs_for_pile(recs, n_main, fig)
    sweeps = depth_sweep(recs)
    md += paired_section(recs)
    if sweeps:
        _fig_depth(recs, sweeps, fig / "depth_sweep.png")
        md += ["## Performance and predictions against depth (Fig. 5)\n\n",
               "![depth](figures/depth_sweep.png)\n\n",
               "The bands are the 95 % confidence intervals of the mean paired gain over "
               "d = 1 across the piles (paired t).\n\n",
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
            md.append(f"\nN = {n}: the executed gain stops growing at d = "
                      f"{saturation_depth(recs, n)} (the smallest depth not significantly "
                      f"worse than the best, paired t at 95 %; predicted: d = "
                      f"{saturation_depth(recs, n, 'predicted')}); within "
                      f"{CONVERGENCE:.1%} of the best mean objective: predicted "
                      f"{convergence_depth(sw, 1)}, executed {convergence_depth(sw, 0)}.\n\n")
        _fig_per_cycle(recs, fig / "predictions_per_cycle.png", n_main)
        md += ["## Predictions per cycle (Fig. 6)\n\n",
               "![per cycle](figures/predictions_per_cycle.png)\n\n"]
    md += _loops_and_predictions(recs)
    md += _weights(recs)
    md += _wall_clock(folder, recs, jobs, floor)
    return md


def _figs_for_pile(recs, horizon, fig) -> list[str]:
    from wlplan.engine.plots import plot_dig_sequence, plot_pile_pair, plot_subtasks

    first = sorted({r.pile for r in recs}, key=_pile_order)[0]
    picks = [r for r in recs if r.pile == first and len(r.cycles) == horizon
             and _is_default(r) and not r.closed_loop]
    base = [r for r in picks if r.strategy in BASELINES]
    md = [f"## Pile {first}: piles after loading (Fig. 3) and per-cycle split (Fig. 4)\n\n"]
    if not base:
        md.append(f"No open-loop baseline search of pile {first} with w = [2, 1, 1] at "
                  f"N = {horizon}, so Figs. 3 and 4 are not drawn.\n\n")
    for r in sorted(base, key=lambda r: BASELINES.index(r.strategy)):
        name = r.strategy
        pred, ex = _pile_after(r, 5, kind="predicted"), _pile_after(r, 5)
        if ex is None:
            md.append(f"No piles.zarr beside the {name} search of pile {first}, so its Fig. 3 "
                      "is not drawn: run the job with plots = true or save_piles = true to "
                      "get it.\n\n")
        else:
            k = ex[1]
            short = f" (the search has {k} loadings)" if k < 5 else ""
            region, receiver = _overlay(r)
            plot_pile_pair(pred[0], ex[0], fig / f"after5_{name}.png", region=region,
                           receiver=receiver,
                           title=f"{first}: after {k} loadings, {name}{short}",
                           titles=("predicted (world model)", "executed (simulator)"))
            md.append(f"Pile after {k} loadings, {name}: predicted (left) and executed "
                      f"(right){short}.\n\n![{name} after {k}](figures/after5_{name}.png)\n")
        plot_subtasks(r, fig / f"cycles_{name}.png")
        md.append(f"![{name} cycles](figures/cycles_{name}.png)\n\n")
    tree4 = [r for r in picks if r.strategy == "tree" and r.depth == TREE_DEPTH]
    if tree4:
        plot_subtasks(tree4[0], fig / f"cycles_tree-d{TREE_DEPTH}.png")
        md.append(f"Per-cycle subtask costs of tree search d = {TREE_DEPTH} (beside the "
                  "baselines' above).\n\n"
                  f"![tree cycles](figures/cycles_tree-d{TREE_DEPTH}.png)\n\n")
    for d in (1, 4):
        tree = [r for r in picks if r.strategy in ("tree", "greedy") and r.depth == d
                and (r.strategy == "tree" or d == 1)]
        tree.sort(key=lambda r: r.strategy != "tree")
        md.append(f"### Dig sequence, d = {d} (Fig. 9)\n\n")
        hf = _pile_after(tree[0], 0, recs) if tree else None
        if hf is None:
            md.append(f"No d = {d} search of pile {first} at N = {horizon} with a stored pile "
                      "(piles.zarr), so this figure is not drawn.\n\n")
            continue
        region, receiver = _overlay(tree[0])
        plot_dig_sequence(hf[0], tree[0], fig / f"dig_sequence_d{d}.png", region=region,
                          receiver=receiver)
        md.append(f"![d={d}](figures/dig_sequence_d{d}.png)\n\n")
    return md


def _loops_and_predictions(recs) -> list[str]:
    groups = defaultdict(list)
    for r in recs:
        if _is_default(r):
            groups[(len(r.cycles), r.strategy, r.depth, r.closed_loop)].append(r)
    md = ["## Predicted vs executed, open vs closed loop\n\n",
          "| N | strategy | loop | Σ wᵀP predicted | Σ wᵀP executed | executed − predicted |"
          " executed M [t] | piles |\n", "|---|---|---|---|---|---|---|---|\n"]
    for (n, s, d, cl), rs in sorted(groups.items()):
        p = np.mean([r.objective.predicted for r in rs])
        e = np.mean([r.objective.executed for r in rs])
        m = np.mean([r.totals.executed.load.M_kg for r in rs]) / 1e3
        md.append(f"| {n} | {s} d={d} | {'closed' if cl else 'open'} | {p:.3f} | {e:.3f} | "
                  f"{e - p:+.3f} | {m:.1f} | {len(rs)} |\n")
    return md + ["\n"]


def _weights(recs) -> list[str]:
    # Compare like with like: searches that differ in w alone (same strategy, depth,
    # horizon and loop), for each such setting the job holds more than one w for.
    by_setting = defaultdict(lambda: defaultdict(list))
    for r in recs:
        setting = (r.strategy, r.depth, len(r.cycles), r.closed_loop)
        by_setting[setting][r.scenario.weights].append(r)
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
            cyc = [c for r in rs for c in r.cycles]
            ex = [c.executed for c in cyc]
            md.append(
                f"| {name} | {list(w)} | {len(rs)} | "
                f"{np.mean([e.load.M_kg for e in ex]) / 1e3:.2f} | "
                f"{np.mean([e.load.T_s for e in ex]):.1f} | "
                f"{np.mean([e.vturn1.T_s + e.vturn2.T_s for e in ex]):.1f} | "
                f"{np.mean([sum(p.W_J for p in e.parts()) for e in ex]) / 1e6:.3f} | "
                f"{np.mean([c.dig_pose.x_m for c in cyc]):.2f} |\n")
    return md + ["\n"]


def _job_summaries(folder) -> list:
    """Every job.json under ``folder`` as a JobSummary; InputError naming the first bad one."""
    from wlplan.engine.records import JobSummary
    from wlplan.models.errors import InputError

    jobs = []
    for p in sorted(Path(folder).rglob("job.json")):
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{p} is not readable JSON ({exc})") from None
        jobs.append(JobSummary.from_json(data, p))
    return jobs


def _run_key(run) -> str:
    """A run's record less the chain of runs before it: equal for the same run found twice."""
    return json.dumps(replace(run, previous_runs=()).to_json(), sort_keys=True)


def _wall_clock(folder, recs, jobs, floor: dict | None) -> list[str]:
    if not jobs:
        return ["## Wall-clock\n\n",
                f"No job.json under `{folder}`, so the wall-clock was not recorded.\n"]
    # a rerun that reused finished searches keeps the runs that computed them; a run
    # found twice (a job folder copied under the results folder, or chained by two
    # job.json files) is one run: its record, less the chain, is the same
    runs = list({_run_key(r): r for j in jobs for r in (*j.previous_runs, j)}.values())
    jobs = list({_run_key(j): j for j in jobs}.values())
    # a run that reused every search computed nothing and started no workers: count it
    # apart, so the wall-clock and the worker count are those of the runs that computed
    idle = [r for r in runs if r.reused_searches >= len(r.searches)]
    busy = [r for r in runs if r not in idle] or runs
    wall = sum(r.total_wall_clock_s for r in busy)
    req = sum(r.predictions.requested for r in recs)
    comp = sum(r.predictions.computed for r in recs)
    paper = req * PAPER_MS_PER_PREDICTION / 1e3
    machines = {json.dumps(r.machine.to_json(), sort_keys=True) for r in busy}
    where = "; ".join(
        f"{m['cpu']}, {m['cores'] or '?'} cores, {m['memory_gib'] or '?'} GiB, "
        f"Python {m['python']}"
        for m in map(json.loads, sorted(machines))) or "not recorded"
    workers = sorted({len(r.workers) for r in busy})
    stopped = sum(1 for r in busy if r.interrupted)
    resumed = (f", {stopped} of them interrupted and resumed by the next" if stopped else "")
    reruns = "" if not idle or busy is runs else (
        f" {len(idle)} later run(s) reused every search and computed nothing "
        f"({sum(r.total_wall_clock_s for r in idle):.1f} s).")
    return ["## Wall-clock\n\n",
            f"Machine: {where}; Ray workers: {', '.join(map(str, workers))}.\n\n"
            f"Wall-clock of the job(s), start to results written (sum over the {len(busy)} "
            f"run(s) of {len(jobs)} job(s) that computed{resumed}): "
            f"{wall:.1f} s for {req} "
            f"requested predictions ({comp} computed). At the paper's {PAPER_MS_PER_PREDICTION} "
            f"ms per prediction, serial, the same requests would take {paper:.0f} s "
            f"({paper / 3600:.1f} h).{reruns}\n" if math.isfinite(wall) else ""] + \
        _against_ideal(floor, busy)


def _read_floor(folder) -> dict | None:
    """``folder/floor.json`` (``benchmarks/bench_floor.py --json DIR/floor.json``: the
    in-process ms per computed prediction, measured on the job's machine and day), or
    None without one; InputError if it is not bench_floor's output."""
    from wlplan.models.errors import InputError

    path = Path(folder) / "floor.json"
    if not path.exists():
        return None
    try:
        floor = json.loads(path.read_text())
        float(floor["ms_per_computed_prediction"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not bench_floor's --json output ({exc})") from None
    return floor


def _against_ideal(floor: dict | None, busy) -> list[str]:
    """The job graph against the ideal time of its computed predictions at ``floor``'s
    in-process ms each, split over the run's workers."""
    if floor is None:
        return []
    ms = float(floor["ms_per_computed_prediction"])
    graph = sum(r.wall_clock_s for r in busy)
    comp = sum(r.computed_this_run.predictions for r in busy if r.computed_this_run)
    workers = max((len(r.workers) for r in busy), default=0) or 1  # 0: ran in-process
    if not (comp and ms > 0):
        return []
    ideal = comp * ms / 1e3 / workers
    same = all(floor.get("machine") == r.machine.to_json() for r in busy)
    other = "" if same else " (measured on another machine than the job's: not comparable)"
    return [f"\nJob graph {graph:.1f} s against the ideal of its {comp} computed predictions "
            f"at {ms:.3f} ms each in one process (floor.json: bench_floor, "
            f"{floor.get('date', '?')}) on {workers} cores: {ideal:.1f} s, "
            f"×{graph / ideal:.2f}{other}.\n"]
