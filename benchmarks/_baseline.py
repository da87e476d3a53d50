"""Another revision of this repository, importable beside the code being measured: the
baseline of a before/after that is timed in one run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def add_arguments(ap, *, what: str) -> None:
    """``--baseline REV`` (also run REV on ``what``, in this run) and ``--repeat K``
    (runs per side, alternating) on the argument parser ``ap``."""
    ap.add_argument("--baseline", metavar="REV", default=None,
                    help=f"also run git revision REV on {what}, in this run")
    ap.add_argument("--repeat", type=_positive, default=1,
                    help="runs per side, alternating with the baseline's")


def _positive(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


@contextmanager
def baseline_path(rev: str) -> Iterator[str]:
    """A PYTHONPATH under which ``wlplan`` is revision ``rev`` (checked out into a
    temporary ``git worktree``, removed on exit)."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev],
                       check=True, capture_output=True)
        try:
            # Byte-compiled up front, as this code's installation is: otherwise the
            # baseline's first run compiles its modules inside what it times (the modules
            # a job imports lazily, in its job graph).
            subprocess.run([sys.executable, "-m", "compileall", "-q",
                            *(str(tree / name) for name in ("engine", "workers", "models"))],
                           check=False, capture_output=True)
            shim = Path(tmp) / "shim" / "wlplan"
            shim.mkdir(parents=True)
            (shim / "__init__.py").write_text("")
            for name in ("engine", "workers", "models"):
                (shim / name).symlink_to(tree / name)
            yield str(shim.parent)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                           capture_output=True, check=False)


def baseline_weights(pythonpath: str) -> Path:
    """The shipped world-model weights folder of the revision :func:`baseline_path` gave
    ``pythonpath`` for."""
    return Path(pythonpath).resolve().parent / "tree" / "models" / "weights"


def run_protocol(code: str, spec: dict, *, pythonpath: str | None = None) -> dict:
    """``code`` run by a fresh interpreter with ``spec`` as JSON on stdin; its last line of
    stdout, as JSON. ``pythonpath`` (from :func:`baseline_path`) puts another ``wlplan``
    first."""
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    proc = subprocess.run([sys.executable, "-c", code], input=json.dumps(spec), env=env,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"run failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])
