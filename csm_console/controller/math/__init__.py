"""The math: pure functions and small value types, each with its equation tags.

Kinematics, the camera-space view parameters, the control law, the target filter and
its tests, the tremor model, the marker noise, the loop's identification, its gains and
the latency prediction; ``validation`` and ``limits`` below them all.

Rule: the math imports nothing of the project but itself; inside it, ``validation`` and
``limits`` import no other module of it (import-linter contracts).
"""
