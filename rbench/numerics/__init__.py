"""Numerics below everything: SO(d)/SE(d) Lie algebra and the sparse SPD solvers."""
