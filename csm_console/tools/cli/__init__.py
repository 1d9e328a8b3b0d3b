"""``csm-console`` command line.

One parser (``parser``: the top-level options and ``main``) and one module per group of
commands, each with its subcommands' options and one function per subcommand that checks
them and calls into ``controller`` or ``app`` (importing what it needs when it runs, so
that ``csm-console --help`` stays fast):

- ``serving``: ``serve``, ``replay``, ``settings-reference``;
- ``bench``: ``bench``, ``bench-console``, ``bench-page``, ``bench-faults``, ``bench-dynamixel``;
- ``sweep``: ``sweep``, ``sweep-report``;
- ``devices``: ``emulate-firmware``, ``emulate-dynamixel``;
- ``study``: ``demo``, ``reach``, ``draw-rigs``;
- ``common``: what several groups share (the ``--rig`` world).

Rule: the parser above the command groups, which do not import each other, above what
they share (import-linter layers contract). ``python -m csm_console.tools.cli`` runs
``main``.
"""

from __future__ import annotations

import os

# One BLAS / OpenCV thread per process: the bench spreads trials over processes, and
# the per-cycle compute time is specified on one core. Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from csm_console.tools.cli.devices import emulate_dynamixel, emulate_firmware  # noqa: E402
from csm_console.tools.cli.parser import main  # noqa: E402

__all__ = ["emulate_dynamixel", "emulate_firmware", "main"]
