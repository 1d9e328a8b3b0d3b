"""The device drivers' registrations, one module per driver kind: each declares its
rig-file section, its factory and its status model and registers them
(:mod:`csm_console.app.devices.registry`). ``csm_console.app.devices`` imports every
module here, in name order.

Rule: a driver's module imports the registry and its own controller driver, never
another driver's module.
"""
