"""Simulating walks: the hybrid dynamics of a step, diffrax steps and walks (differentiable),
the batched engine and sweeps."""
