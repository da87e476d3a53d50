"""Where a loading changes the pile, against Φ's window (docs/world-model.md, "Φ–ψ mass balance")

    python examples/phi_window.py [--piles 30] [--first 2000000] [--json F]
    python examples/phi_window.py --train [--backs 0.0 0.8] [--samples 10000] [--epochs 10]
                                  [--out DIR]

The world model's mass balance (models.mass_balance) makes Φ's window lose ψ's M / ρ.
That is exact only where all the soil the bucket takes, and all the spill it leaves,
lie inside the window. This draws loadings as ``wlplan dataset`` does (a chain of 30
random loadings per pile, 10 of its poses loaded with the dataset's 5 actions) on
``--piles`` piles nobody trained on (seeds from ``--first``), executes each in the
simulator, and measures, for Φ's 52×52 window over 5.2 m placed at several distances
along the heading (the shipped one from the dig point to 5.2 m ahead) and for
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

With ``--train`` it trains the world model instead with Φ's window at each of
``--backs`` (m behind the dig point; default the shipped 0.0 m, the window that starts
at the dig point, and 0.8 m, the one that holds the spill), on equal budgets: for each,
``wlplan dataset --samples N --seed 0`` and ``wlplan train --epochs-phi E --patience
4``, in a process of its own whose ``models.window.PHI_WINDOW`` is moved (the same
loadings, poses and actions, so the same ψ; only the Φ windows differ). Each is then
measured on its own test piles (Φ's figures of the model card, each against its own
window) and, pile-wide, in eval-model's open-loop rollout beside the simulator on eight
fresh piles (1,000,900–1,000,907, 15 loadings): the mean |Δh| over the changed cells
and the cumulative removed soil.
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
    ("0.8 m behind to 4.4 m ahead", dict(n=52, side=5.2, back=0.8)),
    ("0.4 m behind to 4.8 m ahead", dict(n=52, side=5.2, back=0.4)),
    ("0.0 m behind to 5.2 m ahead (shipped)", dict(n=52, side=5.2, back=0.0)),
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
    rows, xy = [], None
    for step, hf, pose, _acts, results in random_poses(seed, rng_seed=0, chain=30, poses=10,
                                                      actions=5):
        if xy is None:  # the map's cell centres, the same for every loading of the pile
            xy = np.meshgrid(*hf.cell_centres())
        for r in results:
            after = r.heightfield
            dz = np.abs(after.z.astype(np.float64) - hf.z)
            per = []
            for spec in specs:
                loss = float((cutout(hf, pose, spec).astype(np.float64)
                              - cutout(after, pose, spec)).sum() * spec.cell**2)
                inside = _inside(xy, pose, spec)
                per.append((loss, float(dz[~inside].sum() / max(dz.sum(), 1e-12))))
            rows.append((step, r.mass, r.volume_before - r.volume_after, per))
    return rows


def _inside(xy, pose, spec) -> np.ndarray:
    """[ny, nx] bool: the map cells whose centres ``xy`` ([ny, nx] x and y, m) lie inside
    ``spec``'s window at ``pose``."""
    x, y = xy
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


TRAIN_BACKS = (0.0, 0.8)  # --train: m of Φ's window behind the dig point (shipped; spill held)
ROLLOUT_PILES = range(1_000_900, 1_000_908)


def _move_phi_window(back: float):
    """Move Φ's window in this process: ``models.window.PHI_WINDOW`` and every wlplan
    module's name for it (and the window functions' defaults) start ``back`` m behind
    the dig point. Processes forked from this one (the dataset's workers) inherit it."""
    import wlplan.engine.commands.eval_model  # noqa: F401 - the modules that name it
    import wlplan.models.dataset  # noqa: F401
    import wlplan.models.neural  # noqa: F401
    import wlplan.models.training  # noqa: F401
    import wlplan.models.window as W

    old = W.PHI_WINDOW
    new = W.WindowSpec(n=old.n, side=old.side, back=back)
    for name, mod in list(sys.modules.items()):
        if name.startswith("wlplan") and getattr(mod, "PHI_WINDOW", None) is old:
            mod.PHI_WINDOW = new
    for fn in (W.replace, W.replace_heights, W.footprint):
        fn.__defaults__ = tuple(new if d is old else d for d in fn.__defaults__)


def train_one(back: float, samples: int, epochs: int, out: Path) -> dict:
    """Dataset, training and figures of the world model with Φ's window ``back`` m behind
    the dig point (call in a fresh process: it moves the window for good)."""
    import torch
    from wlplan.engine.commands.eval_model import _test_split, rollout
    from wlplan.models import dataset, training
    from wlplan.models.neural import NeuralWorldModel

    _move_phi_window(back)
    out.mkdir(parents=True, exist_ok=True)
    data, weights = out / "data.zarr", out / "weights"
    dataset.generate(data, dataset.DatasetSpec(samples=samples, seed=0), progress=False)
    if not (weights / "world_model.json").exists():  # a rerun keeps what it trained
        training.train(training.TrainConfig(data=str(data), out=str(weights),
                                            epochs_phi=epochs, patience=4),
                       log=lambda line: None)
    torch.set_num_threads(2)
    model = NeuralWorldModel.load(weights)
    acc = training.accuracy(model.phi, model.psi, _test_split(data, weights))
    runs = []
    for k, seed in enumerate(ROLLOUT_PILES):
        steps = rollout(model, seed, steps=15, rng_seed=k)["steps"]
        runs.append({"mae_cm": float(np.mean([s["mae_cm"] for s in steps])),
                     "removed_error": (steps[-1]["removed_model_m3"] - steps[-1]["removed_sim_m3"])
                     / steps[-1]["removed_sim_m3"]})
    return {"back": back, "psi_M": acc["psi_rel_error"]["M"],
            **{k: acc[k] for k in ("phi_rel_error_removed_volume",
                                   "phi_raw_rel_error_removed_volume",
                                   "phi_balance_ceiling_rel_error_removed_volume",
                                   "phi_cell_mae_changed_m", "phi_rel_error_window_volume")},
            "rollout": runs}


def _train(args) -> int:
    import subprocess

    runs = []
    for back in args.backs:  # each in a process of its own: the window is a module constant
        folder = args.out / f"back-{back}-{args.samples}-{args.epochs}"
        proc = subprocess.run([sys.executable, __file__, "--train-one", str(back), "--samples",
                               str(args.samples), "--epochs", str(args.epochs), "--out",
                               str(folder)],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return 1
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    print(f"{args.samples:,} loadings, φ trained {args.epochs} epochs, each Φ window on its own "
          f"test piles; rollouts on {len(ROLLOUT_PILES)} fresh piles, 15 loadings")
    print("| Φ's window | ψ: M | φ alone: removed volume | Φ (balanced): removed volume | "
          "the balance with an exact ψ | Φ: changed-cell MAE | rollout: mean \\|Δh\\| "
          "on changed cells | rollout: cumulative removed soil, mean \\|error\\| |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in runs:
        b = r["back"]
        name = (f"{b:.1f} m behind" if b >= 0 else f"{-b:.1f} m ahead") + \
            f" to {5.2 - b:.1f} m ahead" + (" (shipped)" if b == 0.0 else "")
        ro = r["rollout"]
        print(f"| {name} | {r['psi_M']:.2%} | {r['phi_raw_rel_error_removed_volume']:.1%} | "
              f"{r['phi_rel_error_removed_volume']:.1%} | "
              f"{r['phi_balance_ceiling_rel_error_removed_volume']:.1%} | "
              f"{r['phi_cell_mae_changed_m'] * 100:.2f} cm | "
              f"{np.mean([x['mae_cm'] for x in ro]):.2f} cm | "
              f"{np.mean([abs(x['removed_error']) for x in ro]):.1%} |")
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--piles", type=int, default=30)
    ap.add_argument("--first", type=int, default=2_000_000, help="first pile seed")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--train", action="store_true",
                    help="train the world model with Φ's window at each of --backs, and compare")
    ap.add_argument("--backs", type=float, nargs="+", default=list(TRAIN_BACKS),
                    help="--train: m of Φ's window behind the dig point, one model each")
    ap.add_argument("--train-one", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--samples", type=int, default=10_000, help="--train: loadings per dataset")
    ap.add_argument("--epochs", type=int, default=10, help="--train: φ's epochs")
    ap.add_argument("--out", type=Path, default=Path("/tmp/phi_window"),
                    help="--train: where the datasets and weights go")
    args = ap.parse_args(argv)
    if args.piles < 1 or args.samples < 150 or args.epochs < 1:
        ap.error("--piles must be at least 1, --samples at least 150 (three piles) and "
                 "--epochs at least 1")
    if not all(-0.8 <= b <= 0.8 for b in args.backs):  # a window the rollouts' map holds
        ap.error("--backs must lie in [-0.8, 0.8] m")
    if args.train_one is not None:
        print(json.dumps(train_one(args.train_one, args.samples, args.epochs, args.out)))
        return 0
    if args.train:
        return _train(args)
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
