"""``wlplan train``: fit φ and ψ on a dataset from ``wlplan dataset``."""

from __future__ import annotations

import time
from pathlib import Path

from wlplan.engine.commands._args import finite_float


def register(sub) -> None:
    p = sub.add_parser("train", help="train the neural world model (phi, psi)")
    p.add_argument("--data", type=Path, required=True, metavar="DIR.zarr")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for phi.pt, psi.pt, world_model.json, train_log.json "
                        "(replaced whole; refused if it holds other files)")
    p.add_argument("--seed", type=int, default=0, help="split, initialisation, batch order")
    p.add_argument("--epochs-psi", type=int, default=30, help="epoch bound")
    p.add_argument("--epochs-phi", type=int, default=30, help="epoch bound")
    p.add_argument("--patience", type=int, default=30,
                   help="early-stopping patience, epochs (default 30: train to the epoch bound)")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=finite_float, default=1e-3, help="Adam learning rate")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--quiet", action="store_true", help="no per-epoch log")
    p.set_defaults(func=run)


def run(args) -> int:
    from wlplan.engine.commands._args import check_out_dir
    from wlplan.models.errors import InputError
    from wlplan.models.training import TrainConfig, check_out, train

    if not args.data.exists():
        raise InputError(f"dataset not found: {args.data}")
    check_out_dir(args.out)
    check_out(args.out)  # writable and replaceable, before the training, not after
    cfg = TrainConfig(
        data=str(args.data), out=str(args.out), seed=args.seed, epochs_psi=args.epochs_psi,
        epochs_phi=args.epochs_phi, patience=args.patience, batch=args.batch, lr=args.lr,
        threads=args.threads,
    )
    t0 = time.perf_counter()
    report = train(cfg, log=(lambda s: None) if args.quiet else print)
    acc = report["test"]
    print(f"trained in {time.perf_counter() - t0:.0f} s; test split {acc['n']} loadings on "
          f"{len(report['piles']['test'])} unseen piles")
    e = acc["psi_rel_error"]
    print(f"psi relative error  M {e['M']:.2%}  T {e['T']:.2%}  W {e['W']:.2%}")
    print(f"phi relative error  window volume {acc['phi_rel_error_window_volume']:.2%}  "
          f"removed volume {acc['phi_rel_error_removed_volume']:.2%}  "
          f"cell MAE {acc['phi_cell_mae_m'] * 100:.2f} cm")
    print(f"weights written to {args.out}")
    return 0
