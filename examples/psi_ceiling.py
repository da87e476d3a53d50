"""What limits ψ's accuracy on the v2 simulator? (docs/world-model.md, "What limits ψ")

    python examples/psi_ceiling.py [--samples 10000] [--epochs 12] [--out /tmp/psi_ceiling]
    python examples/psi_ceiling.py --curve --samples 40000
    python examples/psi_ceiling.py --reach [--samples 10000]
    python examples/psi_ceiling.py --training --samples 40000
    python examples/psi_ceiling.py --placement --samples 40000

Trains ψ's architecture (models.networks.Psi's encoder and head; MSE on
standardised M, T, W, Adam, 12 epochs, no mirroring) on three datasets of
``--samples`` loadings drawn as ``wlplan dataset`` draws them, and reports the
validation piles' relative errors, fresh faces and dug faces apart (and below the
table the same on the piles each trained on: how well it fits what it saw):

1. the shipped design: ψ's 36×36 window over 3.6 m;
2. the same data, ψ fed the wider Φ window (52×52 over 5.2 m, from the dig point
   to 5.2 m ahead): how much context beyond ψ's window costs;
3. a simulator whose ground under the tyres does not matter (firm traction and
   rolling resistance everywhere, no climbing), ψ's window: how much the
   approach ground, which the front tyres cross 2.5 m behind the edge,
   outside ψ's window, costs.

With ``--curve`` it trains instead the shipped design on a fifth, two fifths and all
of one dataset's training piles (the same validation piles): whether more data
moves ψ's error.

With ``--reach`` it trains ψ's architecture on the same loadings (the same piles,
poses, actions and split as dataset 1) seen three ways: through the shipped
window; through one that holds both what that window leaves out, 9.6 m square at
0.2 m (48×48 cells) from 3.0 m behind the dig point (the ground the front tyres
cross, 2.5 m behind the edge) to 6.6 m ahead (past the auto-dig's 6 m travel);
and as the simulator's own input, the strip it digs (``models.simulator``'s bucket
frame: 3.4 m behind to 7.0 m ahead, the bucket's width plus 0.3 m of flank on each
side, lanes 0.1 m apart, here every 0.1 m along; 105×32 samples), with ψ's
encoder's last layer sized to it. The third holds what the dig reads (the cells
under the bucket that it cuts lie inside the strip): ψ's error once no window
leaves anything out. It also prints how far the simulator's M, T, W move when a
pose is nudged by less than a cell (2 cm along, 2 cm across, 0.5° of heading):
whether the outcome is a smooth function of what a window resolves.

With ``--training`` it trains ψ exactly as ``wlplan train`` does (its loss with
mirroring, Adam with cosine decay, early stopping on the validation piles, the best
state kept) on one dataset, with the training's settings changed one at a time from
Adam, lr 1e-3, batch 64, patience 4 and 30 epochs; decoupled weight decay (AdamW) 0.01
and 0.1; patience 8 with 60 epochs; batches of 256; a learning rate of 3e-4 with
patience 8 and 60 epochs; and reports each run's errors on the validation, test and
training piles: whether how ψ is trained, rather than what it sees, sets its error.

With ``--placement`` it trains ψ as ``--training``'s first row does (patience 4) on
36×36 windows over 3.6 m placed at six distances along the heading, from 0.8 m
behind the dig point to 0.8 m ahead of it (the shipped 0.6 m behind among them),
each cut from the piles at the dataset's own poses, in its row order (the shipped
placement's windows are the dataset's ``h_psi``): whether the SPEC's window size,
placed elsewhere, sees more of what decides a loading.

With ``--capacity`` it trains the shipped ψ and one at the sizes ψ had in model v1
(16/32/32 encoder channels, a 128-wide head: 91,299 parameters) for ``--epochs``
with the learning rate decaying as in ``wlplan train``, on all of one dataset's
training piles, one on each core: whether ψ fits the loadings it trains on, and
whether a larger ψ generalises better.

Each training run is a few minutes on one core; the datasets take about a
minute per 10,000 loadings on two.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np


def make(path: Path, samples: int, **sim) -> None:
    """A dataset like `wlplan dataset --seed 0`, from a simulator with ``sim`` changed."""
    import wlplan.models.dataset as dataset
    import wlplan.models.simulator as simulator

    if path.exists():
        return
    params = dataclasses.replace(simulator.DEFAULT_PARAMS, **sim)
    # The dataset's workers are forked from this process: they inherit the default.
    simulator.simulate.__kwdefaults__["params"] = params
    try:
        dataset.generate(path, dataset.DatasetSpec(samples=samples, seed=0), progress=False)
    finally:
        simulator.simulate.__kwdefaults__["params"] = simulator.DEFAULT_PARAMS


REACH = dict(n=48, side=9.6, back=3.0)  # the --reach window (models.window.WindowSpec)


def _reach_pile(args) -> dict:
    """One pile's samples of dataset 1 (``wlplan dataset --seed 0``'s draws), with the
    --reach window's cutout and the simulator's strip in place of the windows."""
    from wlplan.models import simulator
    from wlplan.models.dataset import ACTIONS_PER_POSE, CHAIN, random_poses
    from wlplan.models.window import WindowSpec, cutout

    pile, poses = args
    spec = WindowSpec(**REACH)
    out = {"h_reach": [], "h_strip": [], "a_load": [], "mtw": [], "pile": [], "step": [],
           "nudge_step": [], "nudge": []}
    for step, hf, pose, acts, results in random_poses(
            pile, rng_seed=0, chain=CHAIN, poses=poses, actions=ACTIONS_PER_POSE):
        h = cutout(hf, pose, spec)
        # the surface the simulator's dig integrates (its private bucket frame), [u, lane]
        strip = simulator._frame(hf, pose, simulator.DEFAULT_PARAMS).surface[::2]
        for a, r in zip(acts, results, strict=True):
            for k, v in (("h_reach", h), ("h_strip", strip), ("a_load", a),
                         ("mtw", (r.mass, r.time, r.work)), ("pile", pile), ("step", step)):
                out[k].append(v)
        # the pose's first action with the pose nudged: 2 cm along, 2 cm across, 0.5°
        c, s = math.cos(pose[2]), math.sin(pose[2])
        nudged = [simulator.simulate(hf, pose + d, acts[0]) for d in (
            np.array([0.02 * c, 0.02 * s, 0.0]), np.array([-0.02 * s, 0.02 * c, 0.0]),
            np.array([0.0, 0.0, math.radians(0.5)]))]
        out["nudge_step"].append(step)
        out["nudge"].append([(r.mass, r.time, r.work) for r in (results[0], *nudged)])
    return out


def make_reach(path: Path, samples: int) -> None:
    """The --reach window's samples of dataset 1's piles (an .npz), on every core."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    from wlplan.models.dataset import ACTIONS_PER_POSE, FIRST_TRAIN_PILE, SAMPLES_PER_PILE

    if path.exists():
        return
    piles = -(-samples // SAMPLES_PER_PILE)
    jobs = [(FIRST_TRAIN_PILE + e, SAMPLES_PER_PILE // ACTIONS_PER_POSE) for e in range(piles)]
    parts: dict[str, list] = {}
    with ProcessPoolExecutor(os.cpu_count() or 1) as ex:
        for one in ex.map(_reach_pile, jobs):
            for k, v in one.items():
                parts.setdefault(k, []).extend(v)
    arrays = {k: np.asarray(v) for k, v in parts.items()}
    for k in ("h_reach", "h_strip", "a_load"):
        arrays[k] = arrays[k].astype(np.float32)
    arrays["a_load"] = arrays["a_load"].astype(np.float32)
    np.savez(path, **{k: v if k.startswith("nudge") else v[:samples] for k, v in arrays.items()})


def _print_nudges(path: Path) -> dict:
    """How far the simulator's M, T, W move when the pose is nudged by less than a cell:
    mean |change| / mean |value| at each face kind (every pose of the --reach data)."""
    d = np.load(path)
    out = {}
    for face, rows in (("fresh", d["nudge_step"] == 0), ("dug", d["nudge_step"] > 0)):
        base = d["nudge"][rows, 0]
        out[face] = {name: (np.abs(d["nudge"][rows, j] - base).mean(0)
                            / np.abs(base).mean(0)).tolist()
                     for j, name in enumerate(("2 cm along", "2 cm across", "0.5 deg"), 1)}
        print(f"the simulator, pose nudged at {int(rows.sum())} {face}-face poses (M / T / W): "
              + "; ".join(f"{k} " + " / ".join(f"{v:.1%}" for v in vals)
                          for k, vals in out[face].items()))
    return out


V1_SIZES = dict(channels=(16, 32, 32), hidden=128)  # ψ's sizes in model v1: 91,299 parameters


def fit(path: Path, window: str, epochs: int, seed: int = 0, share: float = 1.0,
        sizes: dict | None = None, cosine: bool = False) -> dict:
    """Validation relative errors of ψ's architecture trained on ``window`` of ``path``
    (a dataset, or --reach's .npz; on the first ``share`` of its training piles), at the
    shipped sizes or ``sizes`` (PsiConfig fields); ``cosine``: the learning rate decays
    to 5 % over the epochs, as ``wlplan train``'s does."""
    import torch
    from wlplan.models.dataset import load
    from wlplan.models.networks import Psi, PsiConfig
    from wlplan.models.training import relative_error, split_by_pile

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    d = dict(np.load(path)) if path.suffix == ".npz" else load(path)
    masks = split_by_pile(d["pile"], seed=seed, val=0.1, test=0.1)
    if share < 1.0:
        train_piles = np.unique(d["pile"][masks["train"]])
        keep = train_piles[: max(1, int(round(share * len(train_piles))))]
        masks["train"] = np.isin(d["pile"], keep)
    h = torch.from_numpy(d[window])
    psi = Psi(PsiConfig(n=h.shape[1], **(sizes or {})))  # the shipped sizes, on this window
    if h.shape[1] != h.shape[2]:  # a strip: the code layer takes what the convolutions give
        with torch.no_grad():
            flat = psi.encoder[:-2](h[:1, None]).shape[1]
        psi.encoder[-2] = torch.nn.Linear(flat, psi.cfg.code)
    opt = torch.optim.Adam(psi.parameters(), lr=1e-3)
    sched = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs, eta_min=5e-5)
             if cosine else None)
    a = torch.from_numpy(d["a_load"])
    y = torch.from_numpy(d["mtw"]).float()
    tr, va = (torch.from_numpy(masks[k]) for k in ("train", "val"))
    mu, sd = y[tr].mean(0), y[tr].std(0)

    def f(hh, aa):
        return psi.head_standard(psi.encode(hh), aa)

    ht, at, yt = h[tr], a[tr], (y[tr] - mu) / sd
    rng = np.random.default_rng(seed)
    for _ in range(epochs):
        for idx in np.array_split(rng.permutation(len(ht)), max(len(ht) // 64, 1)):
            idx = torch.from_numpy(idx)
            loss = ((f(ht[idx], at[idx]) - yt[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        if sched is not None:
            sched.step()
    out = {"train_samples": int(masks["train"].sum()),
           "parameters": sum(q.numel() for q in psi.parameters())}
    # the validation piles' errors, and the same on the piles it trained on (how well it fits)
    for split, key in (("val", None), ("train", "on_training_piles")):
        with torch.no_grad():
            pred = (f(h[masks[split]], a[masks[split]]) * sd + mu).double().numpy()
        true, step = d["mtw"][masks[split]], d["step"][masks[split]]
        errs = {}
        for name, rows in (("all", step >= 0), ("fresh", step == 0), ("dug", step > 0)):
            err = relative_error(pred[rows], true[rows])
            errs[name] = {"M": float(err[0]), "T": float(err[1]), "W": float(err[2])}
        if key is None:
            out.update(errs)
        else:
            out[key] = errs
    return out


BASE = {"patience": 4}  # the TrainConfig fields every --training row starts from
TRAINING = {  # --training: wlplan train's ψ fit with one setting changed from BASE
    "Adam, lr 1e-3, batch 64, patience 4, 30 epochs": BASE,
    "AdamW, weight decay 0.01": {**BASE, "weight_decay": 0.01},
    "AdamW, weight decay 0.1": {**BASE, "weight_decay": 0.1},
    "patience 8, 60 epochs": {"patience": 8, "epochs_psi": 60},
    "batch 256": {**BASE, "batch": 256},
    "lr 3e-4, patience 8, 60 epochs": {"lr": 3e-4, "patience": 8, "epochs_psi": 60},
}


def fit_as_trained(path: Path, change: dict, windows: Path | None = None) -> dict:
    """ψ fitted by ``wlplan train``'s own loop (models.training._fit, one thread) with the
    TrainConfig fields of ``change`` (``weight_decay``: AdamW instead of Adam); its
    relative errors M / T / W on each split, all, fresh and dug faces. ``windows``: an
    .npy of ψ windows [N, 36, 36] (m) in the dataset's row order (``make_placed``'s) to
    train on instead of the dataset's own."""
    import torch
    import wlplan.models.training as T
    from wlplan.models.dataset import load
    from wlplan.models.networks import Psi

    change = dict(change)
    decay = change.pop("weight_decay", 0.0)
    torch.set_num_threads(1)
    d = load(path)
    masks = T.split_by_pile(d["pile"], seed=0, val=0.1, test=0.1)
    cfg = T.TrainConfig(data=str(path), out="-", threads=1, **change)
    h = torch.from_numpy(d["h_psi"] if windows is None else np.load(windows))
    a = torch.from_numpy(d["a_load"])
    y = torch.from_numpy(d["mtw"]).float()
    tr = masks["train"]
    rng = T._seed(cfg.seed, None)
    psi = Psi(cfg.psi)
    psi.y_mean.copy_(y[tr].mean(0))
    psi.y_std.copy_(y[tr].std(0).clamp_min(1e-6))
    optimizer = (None if not decay else
                 lambda params, lr: torch.optim.AdamW(params, lr=lr, weight_decay=decay))
    fitted = T._fit(psi, T._psi_loss, (h, a, y), masks, cfg, cfg.epochs_psi, rng,
                    lambda line: None, name="psi", optimizer=optimizer)
    with torch.no_grad():
        pred = psi(h, a).double().numpy()
    out = {"epochs": fitted["epochs"], "best_val_loss": fitted["best_val_loss"],
           "train_samples": int(tr.sum())}
    for split in ("val", "test", "train"):
        out[split] = {}
        for name, rows in (("all", d["step"] >= 0), ("fresh", d["step"] == 0),
                           ("dug", d["step"] > 0)):
            r = masks[split] & rows
            err = T.relative_error(pred[r], d["mtw"][r])
            out[split][name] = {"M": float(err[0]), "T": float(err[1]), "W": float(err[2])}
    return out


PLACEMENTS = (0.8, 0.6, 0.2, -0.2, -0.5, -0.8)  # --placement: m of ψ's window behind the dig point


def _placed_pile(args) -> np.ndarray:
    """One pile's ψ windows [len(PLACEMENTS), n, 36, 36] (m) at each placement, for the
    ``n`` samples ``wlplan dataset --seed 0`` draws on it (the same poses, in its order)."""
    from wlplan.models.dataset import ACTIONS_PER_POSE, CHAIN, random_poses
    from wlplan.models.window import PSI_WINDOW, WindowSpec, cutout

    pile, n = args
    specs = [WindowSpec(PSI_WINDOW.n, PSI_WINDOW.side, back) for back in PLACEMENTS]
    out = []
    for _, hf, pose, acts, _ in random_poses(pile, rng_seed=0, chain=CHAIN,
                                             poses=-(-n // ACTIONS_PER_POSE),
                                             actions=ACTIONS_PER_POSE):
        windows = np.stack([cutout(hf, pose, spec) for spec in specs])
        out.extend([windows] * len(acts))
    return np.stack(out[:n], axis=1).astype(np.float32)


def make_placed(path: Path, samples: int) -> None:
    """``path``/``{back:+.1f}.npy`` [samples, 36, 36] for each of PLACEMENTS: ψ's window
    at that placement for each sample of the ``--samples`` dataset, in its row order
    (cut from the piles on every core; the 0.6 m one is the dataset's own ``h_psi``)."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    from wlplan.models.dataset import DatasetSpec

    if path.exists():
        return
    spec = DatasetSpec(samples=samples, seed=0)
    jobs = [(spec.first_pile + e, b - a) for e, (a, b) in
            ((e, spec.rows(e)) for e in range(spec.episodes))]
    with ProcessPoolExecutor(os.cpu_count() or 1) as ex:
        parts = list(ex.map(_placed_pile, jobs))
    tmp = path.with_name(path.name + ".tmp")
    tmp.mkdir(parents=True, exist_ok=True)
    for k, back in enumerate(PLACEMENTS):
        np.save(tmp / f"{back:+.1f}.npy", np.concatenate([p[k] for p in parts]))
    tmp.rename(path)


def _print_training(runs: dict, args, first: str = "ψ trained with") -> None:
    print(f"{args.samples} loadings, ψ fitted as wlplan train fits it; relative error "
          "M / T / W")
    print(f"| {first} | epochs run | validation: all | dug faces | test: all | dug faces "
          "| own training piles: all |\n| --- | --- | --- | --- | --- | --- | --- |")
    for name, r in runs.items():
        cells = [" / ".join(f"{r[s][k][q]:.1%}" for q in "MTW")
                 for s, k in (("val", "all"), ("val", "dug"), ("test", "all"), ("test", "dug"),
                              ("train", "all"))]
        print(f"| {name} | {r['epochs']} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--out", type=Path, default=Path("/tmp/psi_ceiling"))
    ap.add_argument("--curve", action="store_true",
                    help="the shipped design on growing shares of the training piles")
    ap.add_argument("--reach", action="store_true",
                    help="the shipped window beside one that holds the tyres' ground and the "
                         "auto-dig's reach")
    ap.add_argument("--capacity", action="store_true",
                    help="the shipped ψ and one of v1's sizes trained --epochs with cosine "
                         "decay on all of one dataset's training piles, side by side")
    ap.add_argument("--training", action="store_true",
                    help="ψ fitted as wlplan train fits it, with its settings changed one at "
                         "a time (weight decay, patience, batch, learning rate)")
    ap.add_argument("--placement", action="store_true",
                    help="ψ's 36x36 window placed from 0.8 m behind to 0.8 m ahead of the dig "
                         "point, fitted as wlplan train fits it")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.samples < 150 or args.epochs < 1:  # 50 loadings a pile: three piles to split
        ap.error("--samples must be at least 150 (three piles) and --epochs at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    base = args.out / f"shipped-{args.samples}.zarr"
    firm = args.out / f"firm_ground-{args.samples}.zarr"
    make(base, args.samples)
    if args.curve:
        runs = {f"{share:.0%} of the training piles": fit(base, "h_psi", args.epochs,
                                                         share=share)
                for share in (0.2, 0.4, 1.0)}
        _print(runs, args, "ψ trained on")
        return 0
    if args.training:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(2) as ex:  # one core each
            jobs = {name: ex.submit(fit_as_trained, base, change)
                    for name, change in TRAINING.items()}
            runs = {k: f.result() for k, f in jobs.items()}
        _print_training(runs, args)
        return 0
    if args.placement:
        from concurrent.futures import ProcessPoolExecutor

        placed = args.out / f"placed-{args.samples}"
        make_placed(placed, args.samples)
        with ProcessPoolExecutor(2) as ex:  # one core each
            jobs = {(f"{back:.1f} m behind the dig point to {3.6 - back:.1f} m ahead" if back > 0
                     else f"{-back:.1f} m ahead of the dig point to {3.6 - back:.1f} m ahead")
                    + (" (shipped)" if back == 0.6 else ""):
                    ex.submit(fit_as_trained, base, BASE, placed / f"{back:+.1f}.npy")
                    for back in PLACEMENTS}
            runs = {k: f.result() for k, f in jobs.items()}
        _print_training(runs, args, first="ψ's window, 36×36 over 3.6 m, from")
        return 0
    if args.capacity:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(2) as ex:  # one core each
            jobs = {f"ψ, the shipped sizes ({args.epochs} epochs)":
                    ex.submit(fit, base, "h_psi", args.epochs, cosine=True),
                    f"ψ at v1's sizes: 16/32/32 channels, 128 wide ({args.epochs} epochs)":
                    ex.submit(fit, base, "h_psi", args.epochs, sizes=V1_SIZES, cosine=True)}
            runs = {k: f.result() for k, f in jobs.items()}
        _print(runs, args, "ψ trained on")
        return 0
    if args.reach:
        reach = args.out / f"reach-{args.samples}.npz"
        make_reach(reach, args.samples)
        runs = {"psi window (shipped: 3.6 m at 0.1 m, 0.6 m back)": fit(base, "h_psi", args.epochs),
                "9.6 m at 0.2 m, 3.0 m back to 6.6 m ahead": fit(reach, "h_reach", args.epochs),
                "the simulator's strip (3.4 m back to 7.0 m ahead, 3.2 m wide)":
                    fit(reach, "h_strip", args.epochs)}
        _print(runs, args, "ψ trained on")
        runs["nudges"] = _print_nudges(reach)
        if args.json:
            args.json.write_text(json.dumps(runs, indent=1))
        return 0
    make(firm, args.samples, traction_loose=0.65, rolling_loose=0.01, climb_share=0.0)
    runs = {"psi window (shipped)": fit(base, "h_psi", args.epochs),
            "phi window (5.2 m)": fit(base, "h_phi", args.epochs),
            "psi window, firm ground under the tyres": fit(firm, "h_psi", args.epochs)}
    _print(runs, args, "ψ trained on")
    return 0


def _print(runs: dict, args, first: str) -> None:
    print(f"{args.samples} loadings per dataset, {args.epochs} epochs; relative error "
          "M / T / W on the validation piles")
    print(f"| {first} | training loadings | all | fresh faces | dug faces |\n"
          "| --- | --- | --- | --- | --- |")
    for name, r in runs.items():
        cells = [" / ".join(f"{r[k][q]:.1%}" for q in "MTW") for k in ("all", "fresh", "dug")]
        print(f"| {name} | {r['train_samples']:,} | " + " | ".join(cells) + " |")
    for name, r in runs.items():
        fit = r["on_training_piles"]
        cells = ["{} {}".format(k, " / ".join(f"{fit[k][q]:.1%}" for q in "MTW"))
                 for k in ("all", "fresh", "dug")]
        print(f"{name}, on its own training piles: " + "; ".join(cells))
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))


if __name__ == "__main__":
    sys.exit(main())
