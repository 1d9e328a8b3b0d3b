"""The control: the rig interfaces (``rig``), the clocks and the loop, the cycle, the
pre-plan, the CSM and kinematic controllers with their configuration, the tracking
across cameras, the intercept planner, the joint moves and the safety checks.

Rule: control imports only the math and the vision; the simulator and the drivers
implement its interfaces and are never imported by it (import-linter layers contract).
"""
