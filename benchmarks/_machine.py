"""The machine line every benchmark prints first: what a reader needs to compare figures."""

from __future__ import annotations

import time


def machine_line(extra: str = "") -> str:
    """``machine: CPU, cores, memory, Python, date[; extra]``."""
    from wlplan.engine.records import Machine

    m = Machine.here()
    text = (f"machine: {m.cpu}, {m.cores} cores, {m.memory_gib} GiB, Python {m.python}, "
            f"{time.strftime('%Y-%m-%d')}")
    return f"{text}; {extra}" if extra else text
