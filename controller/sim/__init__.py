"""The simulated rig: the default whenever no hardware is configured (SPEC.md §6)."""
