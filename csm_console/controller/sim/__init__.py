"""The simulated rig: the default whenever no hardware is configured (docs/math.md §7)."""
