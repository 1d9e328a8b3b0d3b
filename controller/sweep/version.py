"""The code and software versions a sweep's keys and rows carry.

:func:`code_version` hashes the ``controller`` package's sources (what a trial's result
depends on), so a trial key made with other code is run again; :func:`software_versions`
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

# the controller package, whose sources make the code version
_CONTROLLER = Path(__file__).resolve().parents[1]

_PACKAGES = (
    "csm-console",
    "numpy",
    "opencv-python-headless",
    "filterpy",
    "pyarrow",
    "distributed",
)


# tools that read or time sweeps but do not change a trial's row
_NOT_IN_CODE_VERSION = ("sweep_report.py", "sweep_figures.py")


@cache
def code_version() -> str:
    """Content hash of the ``controller`` package's sources: what a trial's result
    depends on (the same on every host that runs the same code, with or without git)."""
    root = _CONTROLLER
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        if path.name in _NOT_IN_CODE_VERSION and path.parent == root:
            continue
        h.update(str(path.relative_to(root)).encode())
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
            ["git", "-C", str(root), "status", "--porcelain", "--", "."],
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
