"""The simulated worlds and devices: the default whenever no hardware is configured
(docs/math.md §7). The project's own world (``rig``: robot, scenes, renderer), the MuJoCo
world (``mujoco_world``, docs/mujoco.md), and the device emulators that speak the real
drivers' protocols (the serial firmware, the Dynamixel bus); what real cameras do to
the rendered frames, for the vision benchmark (``corruptions``, docs/vision.md).

Rule: above the drivers (the emulators reuse their protocol tables) and the control;
nothing in the controller but the studies imports it (import-linter layers contract).
"""
