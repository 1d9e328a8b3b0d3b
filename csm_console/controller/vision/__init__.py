"""The marker detector: finding the rings in a camera image (``detector``), the ring's
geometry (``markers``) and the sub-pixel ellipse fit (``ring_fit``); the vision
benchmark's baseline, a global threshold and a centroid (``baseline``, docs/vision.md).

Rule: vision imports nothing of the project outside this package; it never sees a
simulator or a driver (import-linter contract).
"""
