"""The code and software versions a sweep's keys and rows carry.

:func:`code_version` hashes the sources a trial's result depends on (the
``csm_console.controller`` package and the sweep's own engine), so a trial key made with
other code is run again; :func:`software_versions`
adds the git commit, Python's and the key packages' versions to every row.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import subprocess
import sys
from functools import cache
from pathlib import Path

__all__ = [
    "code_version",
    "software_versions",
]

# the sources that make the code version: the controller package and this one
_SWEEP = Path(__file__).resolve().parent
_CONTROLLER = _SWEEP.parents[1] / "controller"

_PACKAGES = (
    "csm-console",
    "numpy",
    "opencv-python-headless",
    "filterpy",
    "pyarrow",
    "distributed",
)


# the sweep's modules that read, time or parse sweeps but do not change a trial's row
_NOT_IN_CODE_VERSION = ("report.py", "figures.py", "spec.py", "bench.py")


@cache
def code_version() -> str:
    """Content hash of the sources a trial's result depends on: the controller package
    and the sweep's engine (the same on every host that runs the same code, with or
    without git)."""
    h = hashlib.sha256()
    sweep = [p for p in sorted(_SWEEP.glob("*.py")) if p.name not in _NOT_IN_CODE_VERSION]
    for root, paths in ((_CONTROLLER, sorted(_CONTROLLER.rglob("*.py"))), (_SWEEP, sweep)):
        for path in paths:
            h.update(str(path.relative_to(root.parent)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


@cache
def software_versions() -> dict[str, str]:
    """The git commit of the source tree (with ``+dirty`` for uncommitted changes;
    "unknown" outside a checkout), Python's and the key packages' versions."""
    root = _CONTROLLER
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", ".", str(_SWEEP)],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        commit += "+dirty" if dirty else ""
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    out = {"git_commit": commit, "code_version": code_version(), "python": sys.version.split()[0]}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "absent"
    return out
