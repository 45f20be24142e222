"""Running a sweep's runs on a Dask ``distributed`` cluster (``scheduler=ADDRESS``): each run
is a task; each worker builds (and keeps) the instances and initial guesses it needs and
forks the same isolated child as a local sweep (:func:`rbench.sweep.isolation.run_isolated`);
the records come back to the sweep's process, which writes the store.  Named ``cluster``, not
``dask``, so that it is never mistaken for the library.  ``distributed`` is imported only
when a sweep uses it."""
from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

from rbench.run import spec as runs
from rbench.run import reference as reference_mod
from rbench.solve.interface import SolveOptions, Status
from rbench.errors import ConfigError
from rbench.robust.methods import MethodSpec
from rbench.run.record import RunRecord
from rbench.sweep.isolation import hard_timeout, run_isolated, stub

DASK_CONNECT_S = 5.0
"""How long a sweep tries to reach its Dask scheduler before giving up."""


@functools.lru_cache(maxsize=8)
def _worker_instance(spec_json: str):
    """``(instance, reference)`` of an instance's spec (JSON), kept by the worker."""
    import json

    spec = runs.RunSpec.from_dict(json.loads(spec_json))
    inst = runs.build_instance(spec)
    ref = reference_mod.resolve(spec.reference, inst.graph, inst.clean, inst.source_dataset)
    return inst, ref


@functools.lru_cache(maxsize=8)
def _worker_init(spec_json: str, label: str):
    """The initial guess ``label`` on an instance (None for ``file``), kept by the worker."""
    if label == "file":
        return None
    return runs.initial_guess_for(_worker_instance(spec_json)[0], label)


def dask_task(spec_dict: dict[str, Any], limit: float | None):
    """What a Dask worker runs: the instance and initial guess (cached per worker), one
    isolated run."""
    import json

    spec = runs.RunSpec.from_dict(spec_dict)
    inst_spec = dataclasses.replace(spec, method=MethodSpec(), adapter="numpy",
                                    options=SolveOptions())
    key = json.dumps(inst_spec.to_dict(), sort_keys=True)
    inst, ref = _worker_instance(key)
    rec, files = run_isolated(spec, inst, ref, limit, _worker_init(key, spec.options.initial))
    return rec.to_dict(), files


def run_dask(pending, scheduler, timeout_s, record) -> None:
    """Every run of ``pending`` (``(spec, key, instance, reference)``) a task on the cluster
    at ``scheduler``, each result given to ``record(record, key, artifacts)`` as it comes
    back; a scheduler that cannot be reached is a :class:`~rbench.errors.ConfigError`."""
    from distributed import Client, as_completed

    try:
        client = Client(scheduler, timeout=DASK_CONNECT_S)
    except (OSError, ValueError, TimeoutError) as exc:
        raise ConfigError(f"Dask scheduler {scheduler}: cannot connect within "
                          f"{DASK_CONNECT_S:g} s ({exc})") from None
    with client:
        futures = {}
        for spec, key, inst, ref in pending:
            f = client.submit(dask_task, spec.to_dict(), hard_timeout(spec, timeout_s),
                              pure=False, key=f"rbench-{key[:16]}-{time.time_ns()}")
            futures[f] = (spec, key, inst, ref)
        for f in as_completed(futures):
            spec, key, inst, ref = futures.pop(f)
            try:
                rec_dict, files = f.result()
                rec = RunRecord.from_dict(rec_dict)
            except Exception as exc:  # a lost worker or a task error is a failed run
                rec, files = stub(spec, inst, ref, Status.FAILED.value,
                                  f"Dask: {type(exc).__name__}: {exc}", 0.0), {}
            record(rec, key, files)
