"""Imported once by the sweep's fork server (:func:`rbench.sweep.isolation._context`), so
that every run starts with rbench, NumPy, SciPy and the installed back-ends' libraries
already imported -- but never run: a fork of a process that has run OpenMP or a threaded
BLAS hangs."""
import rbench.run.spec  # noqa: F401  (everything a run imports)
from rbench.solve.interface import discover

for _la in discover().values():       # imports each adapter's module and library
    if _la.obj is not None:
        try:
            _la.obj.available()
        except Exception:  # noqa: BLE001 -- an adapter that cannot load is reported per run
            pass
try:
    import sksparse.cholmod  # noqa: F401  (CHOLMOD, when installed)
except ImportError:
    pass
