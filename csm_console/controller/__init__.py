"""The robotics and vision of csm-console, with no web framework, 3D view or pydantic.

Its packages, top to bottom; each imports only the packages below it (an import-linter
layers contract in ``pyproject.toml``):

- :mod:`~csm_console.controller.study`: the paper's protocols as trials, the bench, the
  ablations, the reach bounds and the figures;
- :mod:`~csm_console.controller.sim`: the simulated worlds (the project's own and MuJoCo)
  and the device emulators;
- :mod:`~csm_console.controller.hardware`: the drivers of real devices (serial firmware,
  Dynamixel, OpenCV and Basler cameras);
- :mod:`~csm_console.controller.control`: the control loop, the controllers and the rig
  interfaces that the drivers and the simulator implement;
- :mod:`~csm_console.controller.vision` and :mod:`~csm_console.controller.math`: the
  marker detector, and the math (kinematics, view parameters, the control law, the
  target filter, identification); neither imports the other.
"""
