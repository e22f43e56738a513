"""The code is flake8 and pep257 clean, as ament_flake8 and ament_pep257 would find it.

There is one flake8 test and one pep257 (pydocstyle) test for each ROS package with Python
code (feddpr_msgs has none), for scripts/ and for tests/. The settings are the ones in the
repository's setup.cfg: ament's defaults, less the two flake8 plugins that file says this
project leaves out. A failing test lists every violation.
"""
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from workspace_packages import PYTHON_PACKAGES, SRC

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "setup.cfg"
TARGETS = {
    **{package: SRC / package for package in PYTHON_PACKAGES},
    "scripts": REPO / "scripts",
    "tests": REPO / "tests",
}
# Python files without a .py suffix, which a directory walk would miss.
EXTRA_FILES = {"scripts": [REPO / "scripts" / "feddpr"]}
# Files exempt from linting while they are rewritten elsewhere; none at present.
NOT_YET_LINTED = set()


def files(target: str) -> list[str]:
    """Return the files ament's linters would check in ``target``, relative to the repository.

    That is every .py file in no directory whose name starts with "." or "_"; not the files
    in NOT_YET_LINTED.
    """
    root = TARGETS[target]
    found = [path for path in root.rglob("*.py")
             if not any(part.startswith((".", "_"))
                        for part in path.parent.relative_to(root).parts)]
    found += EXTRA_FILES.get(target, [])
    names = sorted(str(path.relative_to(REPO)) for path in found)
    return [name for name in names if name not in NOT_YET_LINTED]


def lint(tool: str, target: str) -> subprocess.CompletedProcess:
    """Run ``tool`` with setup.cfg's settings on the files of ``target``."""
    if importlib.util.find_spec(tool) is None:
        pytest.skip(f"{tool} is not installed in this interpreter ({sys.executable}); "
                    "requirements/python.txt pins it and `scripts/feddpr setup` installs it")
    names = files(target)
    assert names, f"no Python files found in {TARGETS[target]}"
    return subprocess.run([sys.executable, "-m", tool, f"--config={CONFIG}", *names],
                          capture_output=True, text=True, cwd=REPO, timeout=300)


@pytest.mark.parametrize("target", TARGETS)
def test_flake8(target):
    result = lint("flake8", target)
    assert result.returncode == 0, (
        f"flake8 found violations in {target} (settings: setup.cfg [flake8]):\n"
        f"{result.stdout}{result.stderr}")


@pytest.mark.parametrize("target", TARGETS)
def test_pep257(target):
    result = lint("pydocstyle", target)
    assert result.returncode == 0, (
        f"pydocstyle found violations in {target} (settings: setup.cfg [pydocstyle]):\n"
        f"{result.stdout}{result.stderr}")
