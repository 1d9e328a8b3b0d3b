"""The studies: the paper's protocols as trials (``trials``, shared by the bench and the
console), their runs on the simulated rig (``experiments``), the bench and its report,
the reach bounds, the figures and the toy demo.

Rule: the top of the controller; nothing in the controller imports it
(import-linter layers contract).
"""
