"""The studies: the paper's protocols as trials (``trials``, shared by the bench and the
console), their runs on the simulated rig (``experiments``), the bench and its report,
the reach bounds, the figures, the toy demo and the vision benchmark (``vision_bench``,
docs/vision.md).

Rule: the top of the controller; nothing in the controller imports it
(import-linter layers contract).
"""
