"""What limits ψ's accuracy on the v2 simulator? (docs/world-model.md, "What limits ψ")

    python examples/psi_ceiling.py [--samples 10000] [--epochs 12] [--out /tmp/psi_ceiling]
    python examples/psi_ceiling.py --curve --samples 40000

Trains ψ's architecture (models.networks.Psi's encoder and head; MSE on
standardised M, T, W, Adam, 12 epochs, no mirroring) on three datasets of
``--samples`` loadings drawn as ``wlplan dataset`` draws them, and reports the
validation piles' relative errors, fresh faces and dug faces apart:

1. the shipped design: ψ's 36×36 window over 3.6 m;
2. the same data, ψ fed the wider Φ window (52×52 over 5.2 m, 0.8 m back to
   4.4 m ahead): how much context beyond ψ's window costs;
3. a simulator whose ground under the tyres does not matter (firm traction and
   rolling resistance everywhere, no climbing), ψ's window: how much the
   approach ground, which the front tyres cross 2.5 m behind the edge,
   outside ψ's window, costs.

With ``--curve`` it trains instead the shipped design on a fifth, two fifths and all
of one dataset's training piles (the same validation piles): whether more data
moves ψ's error.

Each training run is a few minutes on one core; the datasets take about a
minute per 10,000 loadings on two.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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


def fit(path: Path, window: str, epochs: int, seed: int = 0, share: float = 1.0) -> dict:
    """Validation relative errors of ψ's architecture trained on ``window`` of ``path``
    (on the first ``share`` of its training piles)."""
    import torch
    from wlplan.models.dataset import load
    from wlplan.models.networks import Psi, PsiConfig
    from wlplan.models.training import relative_error, split_by_pile

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    d = load(path)
    masks = split_by_pile(d["pile"], seed=seed, val=0.1, test=0.1)
    if share < 1.0:
        train_piles = np.unique(d["pile"][masks["train"]])
        keep = train_piles[: max(1, int(round(share * len(train_piles))))]
        masks["train"] = np.isin(d["pile"], keep)
    h = torch.from_numpy(d[window])
    psi = Psi(PsiConfig(n=h.shape[1]))  # the shipped sizes, on this window
    opt = torch.optim.Adam(psi.parameters(), lr=1e-3)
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
    with torch.no_grad():
        pred = (f(h[va], a[va]) * sd + mu).double().numpy()
    true, step = d["mtw"][masks["val"]], d["step"][masks["val"]]
    out = {"train_samples": int(masks["train"].sum())}
    for name, rows in (("all", step >= 0), ("fresh", step == 0), ("dug", step > 0)):
        err = relative_error(pred[rows], true[rows])
        out[name] = {"M": float(err[0]), "T": float(err[1]), "W": float(err[2])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--out", type=Path, default=Path("/tmp/psi_ceiling"))
    ap.add_argument("--curve", action="store_true",
                    help="the shipped design on growing shares of the training piles")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.samples < 100 or args.epochs < 1:
        ap.error("--samples must be at least 100 and --epochs at least 1")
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
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))


if __name__ == "__main__":
    sys.exit(main())
