"""Numeric helpers shared by the core's kernels (estimation and planning); pure, no I/O."""
