"""The one exception type that means "the caller gave us bad input"."""


class InputError(ValueError):
    """Bad input (shape, NaN, pose off the map, ...). The message names the problem.

    The CLI turns it into a one-line error with exit code 2; library callers can
    catch it as a plain ``ValueError``.
    """
