"""What the distribution installs: every package and its data, under the one name `wlplan`.

The repository keeps engine/, workers/ and models/ as top-level folders and
pyproject.toml maps them to wlplan.engine, wlplan.workers and wlplan.models
with an explicit package list; these tests keep that list whole and check that
a foreign top-level ``models`` (or ``engine``, ``workers``) cannot get in the
way. The built wheel itself is installed and run by ``.ci/run``.
"""

import glob
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SETUPTOOLS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _folder(package: str) -> Path:
    """The repository folder of an installed package name, by the package-dir mapping."""
    for name, folder in SETUPTOOLS["package-dir"].items():
        if package == name or package.startswith(name + "."):
            return ROOT / folder / Path(*package[len(name):].split(".")[1:])
    raise AssertionError(f"{package} is outside every package-dir mapping")


def test_the_package_list_names_every_package_folder():
    listed = set(SETUPTOOLS["packages"])
    found = {".".join([name, *init.parent.relative_to(ROOT / folder).parts])
             for name, folder in SETUPTOOLS["package-dir"].items()
             for init in (ROOT / folder).rglob("__init__.py")}
    assert found - listed == set(), "folders with an __init__.py that pyproject.toml omits"
    missing = [p for p in listed if not _folder(p).is_dir()]
    assert missing == [], "pyproject.toml lists packages that have no folder"


def test_every_file_in_the_data_packages_is_shipped():
    data = SETUPTOOLS["package-data"]
    for package in set(SETUPTOOLS["packages"]):
        folder = _folder(package)
        if (folder / "__init__.py").exists():
            continue  # a code package: setuptools ships its modules
        globs = data.get(package)
        assert globs, f"{package} holds only data, but package-data names none of it"
        files = {f.relative_to(folder).as_posix() for f in folder.rglob("*") if f.is_file()}
        assert files, f"{folder} is empty"
        # setuptools expands package-data with glob(..., recursive=True), as here
        shipped = {g for pattern in globs
                   for g in glob.glob(pattern, root_dir=folder, recursive=True)}
        assert sorted(files - shipped) == [], f"files of {package} its package-data misses"


@pytest.mark.slow
def test_wlplan_runs_beside_another_projects_top_level_models(tmp_path):
    """wlplan imports its packages as wlplan.*, never as top-level models, engine or
    workers, which other projects install too: with such packages first on the path
    (driver and Ray workers alike), a job runs and none of them is imported."""
    other = tmp_path / "other"
    for name in ("models", "engine", "workers"):
        (other / name).mkdir(parents=True)
        (other / name / "__init__.py").write_text(
            "from pathlib import Path\n"
            f"(Path(__file__).parents[1] / 'imported-{name}').touch()\n")
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\nsave_piles = false\n'
                                       '[[sweep]]\npiles = [0]\nstrategies = ["greedy"]\n')
    env = dict(os.environ, PYTHONPATH=str(other), RAY_USAGE_STATS_ENABLED="0",
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    check = subprocess.run([sys.executable, "-c", "import models; print(models.__file__)"],
                           capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert check.stdout.strip() == str(other / "models" / "__init__.py")  # first on the path
    (other / "imported-models").unlink()
    r = subprocess.run([sys.executable, "-m", "wlplan.engine.cli", "run", "job.toml", "--out",
                        "out", "--workers", "1", "--quiet"], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in other.glob("imported-*")) == []
    job = json.loads((tmp_path / "out" / "job.json").read_text())
    assert len(job["workers"]) == 1 and job["workers"][0]["calls"] > 0  # an actor ran too
