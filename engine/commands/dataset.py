"""``wlplan dataset``: random loadings from the reference simulator into a Zarr store."""

from __future__ import annotations

from pathlib import Path

# Pile seeds 0..99 are kept from training: 0-9 are the paper's ten evaluation piles
# (SPEC), 10-19 the study's second ten, 20-29 the simulator's smoothness check.
EVAL_PILES = 100


def register(sub) -> None:
    p = sub.add_parser("dataset", help="generate world-model training data (Zarr)")
    p.add_argument("--samples", type=int, default=20_000, help="loadings in total")
    p.add_argument("--seed", type=int, default=0, help="seeds poses and actions")
    p.add_argument("--first-pile", type=int, default=100,
                   help="pile seed of the first episode (0-99 are kept for evaluation)")
    p.add_argument("--per-pile", type=int, default=50,
                   help="samples per pile: poses × actions (default 10 × 5)")
    p.add_argument("--actions", type=int, default=5,
                   help="actions loaded at each sampled pose (initial guess, 2 near it, "
                        "the rest uniform)")
    p.add_argument("--chain", type=int, default=30,
                   help="chained loadings per pile (poses on faces dug 0 .. chain-1 times)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes (default: all cores; at most 4 per core, never more "
                        "than piles to compute)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR.zarr")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from wlplan.models.dataset import DatasetSpec, generate
    from wlplan.models.errors import InputError

    if args.out.suffix != ".zarr":
        raise InputError(f"--out must end in .zarr, got {args.out}")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    spec = DatasetSpec(samples=args.samples, seed=args.seed, first_pile=args.first_pile,
                       per_pile=args.per_pile, actions=args.actions, chain=args.chain)
    if spec.first_pile < EVAL_PILES:
        import sys

        # allowed (a study of leakage, say), but a model trained on these has seen the
        # piles its plans are judged on (docs/world-model.md)
        print(f"wlplan dataset: warning: pile seeds {spec.first_pile}.."
              f"{min(EVAL_PILES, spec.first_pile + spec.episodes) - 1} are kept for "
              "evaluation (0-99); --first-pile 100 (the default) keeps them out",
              file=sys.stderr)
    n = generate(args.out, spec, workers=args.workers, progress=not args.quiet)
    print(f"{args.out}: {spec.samples} loadings at {spec.poses} pose{'s' * (spec.poses != 1)} × "
          f"{spec.actions} "
          f"actions on {spec.episodes} piles (seeds {spec.first_pile}.."
          f"{spec.first_pile + spec.episodes - 1}); {n} piles computed now")
    return 0
