"""The console service: the FastAPI app (``main``), its routes, the runtime that runs
the rig and the control loop, the device registry, trials and their store, recording,
the control lease, the 3D view and the settings.

Rule: the service imports the controller and nothing of the tools (an import-linter
layers contract, ``pyproject.toml``); inside it, ``main`` is above the routes, the routes
above the runtime, the runtime above the rig files, the devices and the state.
"""
