"""The MuJoCo world: the true robot as rigid-body physics and MuJoCo's offscreen cameras
(docs/mujoco.md). Needs the optional ``mujoco`` extra.

Importing the package sets ``MUJOCO_GL=egl`` unless it is set already: the cameras render
headless on the CPU through EGL (Mesa's software rasteriser).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
