"""``wlplan dataset``: random loadings from the reference simulator into a Zarr store."""

from __future__ import annotations

from pathlib import Path

EVAL_PILES = 10  # pile seeds 0..9: the paper's ten evaluation piles (SPEC)


def register(sub) -> None:
    p = sub.add_parser("dataset", help="generate world-model training data (Zarr)")
    p.add_argument("--samples", type=int, default=10_000, help="loadings in total")
    p.add_argument("--seed", type=int, default=0, help="seeds poses and actions")
    p.add_argument("--first-pile", type=int, default=100,
                   help="pile seed of the first episode (0-9 are the evaluation piles)")
    p.add_argument("--per-pile", type=int, default=31,
                   help="chained loadings per pile (0 .. per-pile-1 earlier loadings)")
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
                       per_pile=args.per_pile)
    if spec.first_pile < EVAL_PILES:
        import sys

        # allowed (a study of leakage, say), but a model trained on these has seen the
        # piles its plans are judged on (docs/world-model.md)
        print(f"wlplan dataset: warning: pile seeds {spec.first_pile}.."
              f"{min(EVAL_PILES, spec.first_pile + spec.episodes) - 1} are evaluation piles "
              "(0-9); --first-pile 100 (the default) keeps them out", file=sys.stderr)
    n = generate(args.out, spec, workers=args.workers, progress=not args.quiet)
    print(f"{args.out}: {spec.samples} loadings on {spec.episodes} piles "
          f"(seeds {spec.first_pile}..{spec.first_pile + spec.episodes - 1}); "
          f"{n} piles computed now")
    return 0
