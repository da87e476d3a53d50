"""``wlplan pile``: render a pile with the dig region, receiver and listup candidates."""

from __future__ import annotations

from pathlib import Path

from engine.commands._piles import add_pile_args, pile_from_args


def register(sub) -> None:
    p = sub.add_parser("pile", help="render a pile as a PNG with its listup candidates")
    add_pile_args(p)
    p.add_argument("--out", type=Path, default=Path("pile.png"), help="PNG to write")
    p.set_defaults(func=run)


def run(args) -> int:
    from engine.plots import plot_pile
    from models.errors import InputError
    from models.listup import listup
    from models.scenario import DIG_REGION, RECEIVER_POSE

    if args.out.suffix.lower() != ".png":
        raise InputError(f"--out must name a .png file, got {args.out}")
    hf = pile_from_args(args)
    cands = listup(hf)
    name = f"seed {args.seed}" if args.pile is None else str(args.pile)
    plot_pile(hf, args.out, region=DIG_REGION, receiver=RECEIVER_POSE, candidates=cands,
              title=f"pile {name}: {hf.volume():.1f} m3 of soil, {len(cands)} candidates")
    print(f"wrote {args.out} ({len(cands)} listup candidates)")
    return 0
