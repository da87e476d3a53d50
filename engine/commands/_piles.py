"""Loading a pile for a CLI command: a reference seed or a ``.npy`` heightfield."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from models.errors import InputError
from models.heightfield import Heightfield
from models.pile import reference_pile


def add_pile_args(parser) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--seed", type=int, default=0, help="reference pile seed (0-9: the ten piles)")
    g.add_argument(
        "--pile", type=Path, metavar="FILE.npy",
        help="heightfield [ny, nx] in metres on the reference map's grid",
    )


def pile_from_args(args) -> Heightfield:
    """The pile the user asked for; a clear InputError for a bad file."""
    ref = reference_pile(None, relax_to_repose=False)
    if args.pile is None:
        return reference_pile(args.seed)
    if not args.pile.exists():
        raise InputError(f"pile file not found: {args.pile}")
    try:
        z = np.load(args.pile, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise InputError(f"cannot read {args.pile} as a .npy array: {exc}") from None
    if z.shape != ref.shape:
        raise InputError(
            f"{args.pile}: heightfield shape {z.shape} does not match the reference map "
            f"{ref.shape} (0.1 m cells, x {ref.extent[0]:.0f}..{ref.extent[1]:.0f} m, "
            f"y {ref.extent[2]:.0f}..{ref.extent[3]:.0f} m)"
        )
    return Heightfield(z, ref.origin, ref.cell)
