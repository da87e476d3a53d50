"""Numba compilation where Numba is installed, plain Python where it is not."""

from __future__ import annotations


def jit(fn):
    """fn compiled by Numba in nopython mode (cached on disk), else fn itself.

    The physics loops (repose, the loading integration, the V-turn legs and
    their optimiser) are written as plain loops over floats and arrays so that
    both paths run the same maths; without Numba they are only slower.
    """
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return fn
    return numba.njit(cache=True)(fn)
