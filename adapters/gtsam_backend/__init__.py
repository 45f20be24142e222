"""GTSAM back-end of rbench: exact problem construction (:mod:`.graph`) and solvers
(:mod:`.solve`).  ``gtsam`` is imported only inside this package; rbench's core never
imports it."""
from .graph import build, poses_from_values, rbench_cost
from .solve import solve_gnc, solve_least_squares

__all__ = ["build", "poses_from_values", "rbench_cost", "solve_least_squares", "solve_gnc"]
