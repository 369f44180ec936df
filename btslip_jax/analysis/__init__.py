"""Analyses of the walker: gaits, linearization and LQR, pushes, basins, the virtual
pivot, reflex tuning."""
