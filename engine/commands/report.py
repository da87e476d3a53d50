"""``wlplan report RESULTS_DIR``: Markdown report with figures, from results alone."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("report", help="write a Markdown report with figures from job results")
    p.add_argument("results", type=Path, help="a folder written by `wlplan run`")
    p.add_argument("--out", type=Path, default=None, help="report folder (default RESULTS/report)")
    p.set_defaults(func=run)


def run(args) -> int:
    from wlplan.engine.commands._args import check_out_dir
    from wlplan.engine.report import write_report
    from wlplan.models.errors import InputError

    if not args.results.is_dir():
        raise InputError(f"results folder not found: {args.results}")
    check_out_dir(args.out or args.results / "report")
    path = write_report(args.results, args.out or args.results / "report")
    print(f"wrote {path}")
    return 0
