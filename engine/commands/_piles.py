"""Loading a pile for a CLI command: a reference seed, a ``.npy`` or a Zarr heightfield."""

from __future__ import annotations

from pathlib import Path

from wlplan.models.heightfield import Heightfield


def add_pile_args(parser) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--seed", type=int, default=0, help="reference pile seed (0-9: the ten piles)")
    g.add_argument(
        "--pile", type=Path, metavar="FILE",
        help="heightfield [ny, nx] in metres: a .npy on the reference map's grid, or a Zarr "
             "store (an array's 'origin' attribute places it)",
    )
    parser.add_argument("--array", default=None, metavar="NAME",
                        help="array inside a Zarr --pile group (a plan's piles.zarr: "
                             "predicted or executed)")
    parser.add_argument("--index", type=int, default=None, metavar="K",
                        help="pile K of an [n, ny, nx] Zarr array: in a plan's piles.zarr, "
                             "0 is the initial pile and K the pile after K loadings "
                             "(negative counts from the end)")


def pile_source_from_args(args):
    """The :class:`engine.piles.PileSource` the user asked for."""
    from wlplan.engine.piles import PileSource
    from wlplan.models.errors import InputError

    zarr_only = [f for f, v in (("--array", args.array), ("--index", args.index))
                 if v is not None]
    if zarr_only and (args.pile is None or str(args.pile).endswith(".npy")):
        many = len(zarr_only) > 1
        raise InputError(f"{' and '.join(zarr_only)} {'pick' if many else 'picks'} a pile "
                         f"inside a Zarr --pile store; {'they do' if many else 'it does'} "
                         "not apply to "
                         f"{'a seed' if args.pile is None else args.pile}")
    if args.pile is None:
        return PileSource(seed=args.seed)
    return PileSource(seed=None, path=str(args.pile), array=args.array, index=args.index)


def pile_from_args(args) -> Heightfield:
    """The pile the user asked for; a clear InputError for a bad file (as in a job file)."""
    return pile_source_from_args(args).load()
