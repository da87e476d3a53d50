"""``wlplan cache``: inspect or prune a Zarr state cache."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("cache", help="show the size of a state cache, or prune it")
    p.add_argument("path", type=Path, help="cache store (e.g. OUT/cache.zarr)")
    p.add_argument("--prune-mb", type=float, default=None,
                   help="delete the oldest entries until at most this many MB remain")
    p.set_defaults(func=run)


def run(args) -> int:
    from engine.cache import disk_usage, prune
    from models.errors import InputError

    if not (args.path / "zarr.json").exists():
        raise InputError(f"not a wlplan cache: {args.path}")
    if args.prune_mb is not None:
        if args.prune_mb < 0:
            raise InputError("--prune-mb must be >= 0")
        removed, used = prune(args.path, int(args.prune_mb * 1e6))
        print(f"removed {removed} segments (the oldest); {used / 1e6:.1f} MB left")
    else:
        print(f"{args.path}: {disk_usage(args.path) / 1e6:.1f} MB")
    return 0
