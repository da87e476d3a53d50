"""Argument parsers shared by several sub-commands."""

from __future__ import annotations

import argparse
import math

from models.errors import InputError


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
    """A world pose (x m, y m, θ rad) from CLI values in metres and degrees."""
    return (float(x), float(y), math.radians(theta_deg))


def parse_action(values) -> tuple[float, float, float, float]:
    """Validate a loading action a_load ∈ [0, 1]^4."""
    a = tuple(float(v) for v in values)
    if len(a) != 4:
        raise InputError(f"a_load needs 4 values, got {len(a)}")
    bad = [v for v in a if not (0.0 <= v <= 1.0)]
    if bad:
        raise InputError(f"a_load values must lie in [0, 1], got {list(a)}")
    return a
