"""Running the ``wlplan`` command line from tests: in-process, or as a subprocess.

``wlplan(...)`` calls ``engine.cli.main`` in this process with its output captured,
as a subprocess would see it (stdout, stderr with the warnings a fresh process logs,
the exit code): the many error cases run in milliseconds instead of a fresh Python
with torch and Ray each. ``wlplan_process(...)`` is the real subprocess, for the one
smoke test each entry point keeps.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import subprocess
import sys
import traceback
from dataclasses import dataclass

ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


@dataclass
class Result:
    """What a ``wlplan`` run left: as :class:`subprocess.CompletedProcess` has it."""

    returncode: int
    stdout: str
    stderr: str


def wlplan(*args, cwd=None, **env) -> Result:
    """``wlplan ARGS`` in this process, in folder ``cwd``, with environment ``env`` added
    (and removed again after)."""
    from wlplan.engine.cli import main

    out, err = io.StringIO(), io.StringIO()
    # a fresh process prints WARNING records to stderr (logging's last resort); pytest's
    # own handler would swallow them here
    handler = logging.StreamHandler(err)
    handler.setLevel(logging.WARNING)
    root = logging.getLogger()
    saved = {k: os.environ.get(k) for k in env}
    here = os.getcwd()
    root.addHandler(handler)
    try:
        os.environ.update({k: str(v) for k, v in env.items()})
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:  # argparse's usage errors
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except Exception:  # what the interpreter would print, and its exit code
                traceback.print_exc(file=sys.stderr)
                code = 1
    finally:
        os.chdir(here)
        root.removeHandler(handler)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return Result(code, out.getvalue(), err.getvalue())


def wlplan_process(*args, cwd=None, timeout=300, **env) -> subprocess.CompletedProcess:
    """``wlplan ARGS`` as a fresh process (``python -m wlplan.engine.cli``)."""
    return subprocess.run([sys.executable, "-m", "wlplan.engine.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          env={**os.environ, **ENV, **{k: str(v) for k, v in env.items()}})
