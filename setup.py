"""The build step pyproject.toml cannot declare: the wheel carries the browser UI.

``frontend/`` (at the top of the checkout) stays the source of the UI; building a wheel
copies it into the ``csm_console.app`` package as ``csm_console/app/_frontend``, which
:func:`csm_console.app.main.frontend_dir` finds with ``importlib.resources``. An editable install
copies nothing and serves the live ``frontend/`` of the checkout.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
# what the browser needs; the npm manifests (only for `make vendor`) stay behind
SKIP = shutil.ignore_patterns("node_modules", "package.json", "package-lock.json", ".*")


class BuildPyWithFrontend(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # the editable app serves the checkout's frontend/ directly
        source = ROOT / "frontend"
        if not (source / "index.html").is_file():
            raise RuntimeError(f"cannot build the wheel: no UI at {source}")
        target = Path(self.build_lib) / "csm_console" / "app" / "_frontend"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(source, target, ignore=SKIP)


setup(cmdclass={"build_py": BuildPyWithFrontend})
