"""The C fleet step (fleet_step.c), compiled on first use and cached.

``load()`` returns the extension module, or None where it cannot be had; FleetWorld then
steps with numpy, to the same bits (tests/sim/test_native_step.py), about 5x slower.

The module is built with the C compiler Python was built with (``CC`` overrides it) against
this interpreter's headers, the ones colcon needs for feddpr_msgs' Python type support too,
into ``$FEDDPR_NATIVE_CACHE`` (default ``$XDG_CACHE_HOME/feddpr`` or ``~/.cache/feddpr``),
under a name derived from the source, the interpreter and the flags, so an edit or another
Python builds afresh. ``FEDDPR_NATIVE=0`` turns it off.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import shlex
import subprocess
import sys
import sysconfig
import tempfile
import warnings
from pathlib import Path
from types import ModuleType

SOURCE = Path(__file__).with_name("fleet_step.c")
MODULE_NAME = "_fleet_native"
# Contraction off: numpy's loops round every operation on its own, and so must this code.
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c11")

_loaded: ModuleType | None = None
_tried = False
unavailable_reason: str | None = None


def cache_dir() -> Path:
    if os.environ.get("FEDDPR_NATIVE_CACHE"):
        return Path(os.environ["FEDDPR_NATIVE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "feddpr"


def _compiler() -> list[str]:
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    return shlex.split(cc)


def build_path() -> Path:
    key = hashlib.sha256()
    key.update(SOURCE.read_bytes())
    key.update(repr((sys.version, sys.platform, CFLAGS, _compiler())).encode())
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return cache_dir() / f"{MODULE_NAME}-{key.hexdigest()[:16]}{suffix}"


def _build(target: Path) -> None:
    """Compile into a temporary file and rename it into place.

    Atomic: two processes that build at once both end with a complete module.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".so.tmp")
    os.close(fd)
    try:
        cmd = [*_compiler(), *CFLAGS, f"-I{sysconfig.get_paths()['include']}", str(SOURCE),
               "-o", tmp, "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr.strip()}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _import(path: Path) -> ModuleType:
    loader = importlib.machinery.ExtensionFileLoader(MODULE_NAME, str(path))
    spec = importlib.util.spec_from_file_location(MODULE_NAME, path, loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def step_kind() -> str:
    """Say how the fleet steps in this process: "c" (the compiled step) or "numpy"."""
    return "c" if load() is not None else "numpy"


def load() -> ModuleType | None:
    """Return the compiled module (built now if not cached), or None.

    ``unavailable_reason`` says why it is None; a RuntimeWarning says it once per process.
    """
    global _loaded, _tried, unavailable_reason
    if _tried:
        return _loaded
    _tried = True
    if os.environ.get("FEDDPR_NATIVE", "1").strip() == "0":
        unavailable_reason = "FEDDPR_NATIVE=0"
        return None
    try:
        path = build_path()
        if not path.exists():
            try:
                _build(path)
            except PermissionError:   # a read-only home: build under the temp directory
                path = Path(tempfile.gettempdir()) / f"feddpr-{os.getuid()}" / path.name
                if not path.exists():
                    _build(path)
        _loaded = _import(path)
    except Exception as exc:  # no compiler, no headers, read-only cache: numpy steps
        unavailable_reason = f"{type(exc).__name__}: {exc}"
        warnings.warn(f"feddpr_sim: the C fleet step is unavailable ({unavailable_reason}); "
                      "stepping with numpy (same results, slower)", RuntimeWarning,
                      stacklevel=2)
        _loaded = None
    return _loaded
