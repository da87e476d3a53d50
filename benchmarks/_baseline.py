"""Another revision of this repository, importable beside the code being measured: the
baseline of a before/after that is timed in one run."""

from __future__ import annotations

import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def baseline_path(rev: str) -> Iterator[str]:
    """A PYTHONPATH under which ``wlplan`` is revision ``rev`` (checked out into a
    temporary ``git worktree``, removed on exit)."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev],
                       check=True, capture_output=True)
        try:
            shim = Path(tmp) / "shim" / "wlplan"
            shim.mkdir(parents=True)
            (shim / "__init__.py").write_text("")
            for name in ("engine", "workers", "models"):
                (shim / name).symlink_to(tree / name)
            yield str(shim.parent)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                           capture_output=True, check=False)
