"""Loading a pile for a CLI command: a reference seed, a ``.npy`` or a Zarr heightfield."""

from __future__ import annotations

from pathlib import Path

from models.heightfield import Heightfield
from models.pile import reference_pile


def add_pile_args(parser) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--seed", type=int, default=0, help="reference pile seed (0-9: the ten piles)")
    g.add_argument(
        "--pile", type=Path, metavar="FILE",
        help="heightfield [ny, nx] in metres: a .npy on the reference map's grid, or a Zarr "
             "array store (its 'origin' attribute places it)",
    )


def pile_from_args(args) -> Heightfield:
    """The pile the user asked for; a clear InputError for a bad file (as in a job file)."""
    from engine.scenario import PileSource

    if args.pile is None:
        return reference_pile(args.seed)
    return PileSource(seed=None, path=str(args.pile)).load()
