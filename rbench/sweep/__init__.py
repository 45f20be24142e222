"""Sweeps: a TOML definition (:mod:`.config`) expanded into run specs and run, isolated and
resumable, into the result store (:mod:`.runner`)."""
from rbench.sweep.config import SweepSpec, find_config, load
from rbench.sweep.runner import Summary, run_sweep

__all__ = ["SweepSpec", "Summary", "find_config", "load", "run_sweep"]
