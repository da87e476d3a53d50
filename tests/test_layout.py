"""The floors of the house: benchmarks → engine → workers → models, no import back up;
and every package folder installed (pyproject's explicit ``packages`` list)."""

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLOORS = {"models": set(), "workers": {"models"}, "engine": {"models", "workers"}}


def _imports(path: Path) -> set[str]:
    """The wlplan sub-packages (engine, workers, models) that ``path`` imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        found |= {n.split(".")[1] for n in names if n.startswith("wlplan.") and "." in n}
    return found


@pytest.mark.parametrize("floor", sorted(FLOORS))
def test_imports_point_down_only(floor):
    wrong = {str(p.relative_to(ROOT)): sorted(_imports(p) - FLOORS[floor] - {floor})
             for p in (ROOT / floor).rglob("*.py")}
    assert not {k: v for k, v in wrong.items() if v}


def test_every_package_folder_is_installed():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    for top, folder in cfg["package-dir"].items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            assert ".".join([top, *rel.parts]) in listed, init
