"""``wlplan pile``: render a pile with the dig region, receiver and listup candidates."""

from __future__ import annotations

from pathlib import Path

from wlplan.engine.commands._piles import add_pile_args, pile_from_args


def register(sub) -> None:
    p = sub.add_parser("pile", help="render a pile as a PNG with its listup candidates")
    add_pile_args(p)
    p.add_argument("--out", type=Path, default=Path("pile.png"),
                   help="PNG to write (default pile.png)")
    p.set_defaults(func=run)


def run(args) -> int:
    from wlplan.engine.commands._args import check_out_dir
    from wlplan.engine.plots import plot_pile
    from wlplan.models.atomic import atomic_path
    from wlplan.models.errors import InputError
    from wlplan.models.listup import listup
    from wlplan.models.scenario import DIG_REGION, RECEIVER_POSE

    if args.out.suffix.lower() != ".png":
        raise InputError(f"--out must name a .png file, got {args.out}")
    if args.out.is_dir():
        raise InputError(f"--out {args.out} is a folder; name a .png file")
    check_out_dir(args.out.parent, "--out", shown=args.out)
    hf = pile_from_args(args)
    cands = listup(hf)
    name = f"seed {args.seed}" if args.pile is None else (
        str(args.pile) + (f" {args.array}" if args.array else "")
        + (f"[{args.index}]" if args.index is not None else ""))
    # a failed render leaves an existing PNG as it was
    with atomic_path(args.out) as tmp:
        plot_pile(hf, tmp, region=DIG_REGION, receiver=RECEIVER_POSE, candidates=cands,
                  title=f"pile {name}: {hf.volume():.1f} m3 of soil, {len(cands)} candidates")
    print(f"wrote {args.out} ({len(cands)} listup candidates)")
    return 0
