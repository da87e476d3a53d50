"""Argument parsers shared by several sub-commands."""

from __future__ import annotations

import argparse
import math


def finite_float(text: str) -> float:
    """argparse type: a finite float (``nan``/``inf`` are refused with a clear message)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def pose_from_args(x: float, y: float, theta_deg: float) -> tuple[float, float, float]:
    """A world pose (x m, y m, θ rad) from CLI values in metres and degrees.

    The heading is wrapped to [-180°, 180°] first (exactly: ``math.remainder``), so a
    heading of 1e300° means what it says rather than whatever cos(1.7e298) gives.
    """
    return (float(x), float(y), math.radians(math.remainder(float(theta_deg), 360.0)))


def check_out_dir(path, option: str = "--out", *, shown=None) -> None:
    """Refuse, before any work, a results folder that cannot be one: a file is in the way,
    or the deepest folder of it that exists cannot be written.

    ``shown``: the path the user gave, for the message (default ``path``).
    """
    import os
    import tempfile
    from pathlib import Path

    from wlplan.models.errors import InputError

    if isinstance(path, str) and not path:
        # Path("") is the current folder, which an empty value (an unset variable) never meant
        raise InputError(f"{option}: empty path; name a folder (. for the current one)")
    path = Path(path)
    given = f"{option} {path if shown is None else shown}"
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise InputError(f"{given}: {p} exists and is not a folder")
            break
    else:
        return  # not even the current folder exists: nothing to check against
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"{given}: cannot write in {p}: permission denied")
    # os.access answers yes to root everywhere, and for /proc or /sys: try for real
    # (the probe is removed at once, so a refused command still leaves nothing behind)
    try:
        os.rmdir(tempfile.mkdtemp(dir=p, prefix=".wlplan-probe-"))
    except OSError as exc:
        raise InputError(f"{given}: cannot write in {p}: "
                         f"{exc.strerror or exc}") from None


def check_png(plot: str, flag: str, *, example: str) -> None:
    """Refuse, before any work, a PNG path that cannot be written as given."""
    from pathlib import Path

    from wlplan.models.errors import InputError

    path = Path(plot)
    if path.name.lower() == ".png":
        # no stem, so no suffix: matplotlib would write .png.png and we would report .png
        raise InputError(f"{flag} {plot}: no file name before .png (e.g. {example})")
    if path.suffix.lower() != ".png":
        raise InputError(f"{flag} must name a .png file, got {plot!r}")
    if path.is_dir():
        raise InputError(f"{flag} {plot} is a folder; name a .png file")
    check_out_dir(path.parent, flag, shown=plot)
    if not path.parent.is_dir():
        raise InputError(f"{flag} {plot}: folder {path.parent} does not exist")
