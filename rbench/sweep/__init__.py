"""Sweeps: a TOML definition (:mod:`.config`) expanded into run specs and run, resumable,
into the result store (:mod:`.runner`), each run in its own process (:mod:`.isolation`), on
this machine (:mod:`.local`) or a Dask cluster (:mod:`.cluster`); :mod:`.summary` and
:mod:`.progress` say how it went."""
from rbench.sweep.config import SweepSpec, find_config, load
from rbench.sweep.runner import run_sweep
from rbench.sweep.summary import Summary

__all__ = ["SweepSpec", "Summary", "find_config", "load", "run_sweep"]
