"""csm-console: an operator console and controller that makes a Delta parallel robot
track targets from uncalibrated cameras with velocity-based Camera-Space Manipulation.

Three packages, each importing only those below it (an import-linter layers contract,
``pyproject.toml``):

- :mod:`csm_console.tools`: the command line and the tools around the console (the
  replay server, the benchmarks, the sweep);
- :mod:`csm_console.app`: the console service (REST/WebSocket, the runtime that runs the
  rig, trials, recording, leases);
- :mod:`csm_console.controller`: the robotics and vision, free of the web (its own
  layers are stated in its ``__init__``).
"""
