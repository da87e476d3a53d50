"""``wlplan cache``: inspect or prune a Zarr state cache."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("cache", help="show the size of a state cache, or prune it")
    p.add_argument("path", type=Path, help="cache store (e.g. OUT/cache.zarr)")
    p.add_argument("--prune-mb", type=float, default=None,
                   help="delete segments left by interrupted runs, then the oldest "
                        "entries, until at most this many MB remain")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import math

    from wlplan.engine.cache import CACHE_FORMAT, disk_usage, prune, unindexed_segments
    from wlplan.models.errors import InputError

    meta = args.path / "zarr.json"
    try:
        fmt = json.loads(meta.read_text()).get("attributes", {}).get("format")
    except (OSError, ValueError, AttributeError):
        fmt = None
    # a store of another cache format is still segments and an index: its size is shown
    # and it can be pruned, though jobs refuse to use it
    if not (isinstance(fmt, str) and fmt.startswith("wlplan-cache-")):
        raise InputError(f"not a wlplan cache (no readable {CACHE_FORMAT!r} store): {args.path}")
    other = (f" (format {fmt!r}, of another wlplan version: jobs refuse it, and deleting it "
             "loses nothing they can use)") if fmt != CACHE_FORMAT else ""
    if args.prune_mb is not None:
        if not (math.isfinite(args.prune_mb) and args.prune_mb >= 0):
            raise InputError(f"--prune-mb must be a finite number >= 0, got {args.prune_mb}")
        removed, used = prune(args.path, int(args.prune_mb * 1e6))
        print(f"removed {removed} segments (unindexed first, then the oldest); "
              f"{used / 1e6:.1f} MB left")
    else:
        stray = unindexed_segments(args.path)
        note = (f", of which {sum(disk_usage(s) for s in stray) / 1e6:.1f} MB in "
                f"{len(stray)} unindexed segments left by interrupted runs (--prune-mb "
                "removes those first)") if stray else ""
        print(f"{args.path}: {disk_usage(args.path) / 1e6:.1f} MB{note}{other}")
    return 0
