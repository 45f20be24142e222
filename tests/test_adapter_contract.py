"""Every adapter runs the adapter contract (:mod:`rbench.solve.contract`): rbench's own four,
any other installed plugin, and a tiny third-party adapter defined here and loaded through
an entry point, as a plugin's own test suite would.

Requirements (as tests/conftest.py and tests/test_ceres_backend.py handle them): numpy,
gtsam and g2o are installed by ``make setup``, so an unavailable one fails; Ceres needs the
helper (``make ceres``): without it its contract skips, except with RBENCH_REQUIRE_CERES=1
(CI), where it fails.
"""
import dataclasses
import os
from importlib.metadata import EntryPoint

import numpy as np
import pytest

from adapters.numpy_irls.adapter import NumpyAdapter
from rbench.solve.interface import ENTRY_POINT_GROUP, Status, discover
from rbench.errors import ConfigError
from rbench.solve.contract import AdapterContract

OWN = ("numpy", "gtsam", "g2o", "ceres")


class _Own(AdapterContract):
    """One of rbench's adapters, loaded through its entry point."""

    adapter_name = ""
    require = True

    @pytest.fixture
    def adapter(self):
        la = discover().get(self.adapter_name)
        assert la is not None, f"no {self.adapter_name!r} entry point in {ENTRY_POINT_GROUP}"
        assert la.obj is not None, la.error
        return la.obj

    def unavailable(self, reason):
        if self.require:
            pytest.fail(f"{self.adapter_name} is required but unavailable: {reason}")
        pytest.skip(reason)


class TestNumpy(_Own):
    adapter_name = "numpy"
    library_versions = {"numpy": "2.", "scipy": "1."}


class TestGtsam(_Own):
    adapter_name = "gtsam"
    library_versions = {"gtsam": "4.3"}


class TestG2o(_Own):
    adapter_name = "g2o"
    library_versions = {"g2opy": "2.3"}


class TestCeres(_Own):
    adapter_name = "ceres"
    library_versions = {"ceres": "2."}
    require = os.environ.get("RBENCH_REQUIRE_CERES") == "1"


# any other installed plugin runs the contract too (none in rbench's own environment)
for _name in sorted(set(discover()) - set(OWN)):
    globals()[f"TestPlugin_{_name}"] = type(f"TestPlugin_{_name}", (_Own,),
                                            {"adapter_name": _name})


# ------------------------------------------------------------------ a third-party adapter
class EchoNumpy:
    """A plugin as a third party would write it: rbench's NumPy engine under another
    name (``rbench-echo`` would declare it in its own ``rbench.adapters`` entry point)."""

    name = "echo"

    def __init__(self):
        self._engine = NumpyAdapter()

    def available(self):
        return self._engine.available()

    def capabilities(self):
        return self._engine.capabilities()

    def problem(self, job):
        return self._engine.problem(job)

    def supports(self, method):
        ok = self._engine.supports(method)
        if ok is True and method.kernel == "barron":
            return "echo does not run barron"
        return ok

    def solve(self, graph, method, options):
        ok = self.supports(method)
        if ok is not True:
            raise ConfigError(ok)
        return self._engine.solve(graph, method, options)


class TestThirdPartyPlugin(AdapterContract):
    library_versions = {"numpy": ""}

    @pytest.fixture
    def adapter(self):
        ep = EntryPoint("echo", f"{__name__}:EchoNumpy", ENTRY_POINT_GROUP)
        la = discover([ep])["echo"]
        assert la.obj is not None, la.error
        return la.obj


# ------------------------------------------------------------- every check is able to fail
class Broken(EchoNumpy):
    """Breaks every clause of the contract at once: no versions, ``False`` from
    ``supports``, a reason it ignores, moved poses (not even deterministically), reversed
    weights, no time limit, faults reported as converged, one iteration too many."""

    name = "broken"

    def available(self):
        return dataclasses.replace(super().available(), versions={})

    def supports(self, method):
        return False if method.kernel == "welsch" else super().supports(method)

    def solve(self, graph, method, options):
        r = self._engine.solve(graph, method, dataclasses.replace(options, timeout_s=None))
        bad = r.status in (Status.FAILED, Status.DIVERGED)
        noise = np.random.default_rng().normal(scale=1e-3, size=r.poses.shape)
        return dataclasses.replace(r, poses=r.poses + noise, weights=1.0 - r.weights,
                                   status=Status.CONVERGED if bad else r.status,
                                   iterations=r.iterations + 1)


ARGS = {"test_clean_optimum": (3,), "test_finds_gross_outliers": ("cauchy",),
        "test_timeout": ("gnc-tls",)}


@pytest.mark.parametrize("check", [n for n in dir(AdapterContract) if n.startswith("test_")
                                   and n != "test_is_an_adapter"])
def test_every_check_can_fail(check):
    with pytest.raises((AssertionError, pytest.fail.Exception)):
        getattr(AdapterContract(), check)(Broken(), *ARGS.get(check, ()))


def test_a_non_adapter_fails():
    with pytest.raises(AssertionError):
        AdapterContract().test_is_an_adapter(object())


class Crashing(EchoNumpy):
    def solve(self, graph, method, options):
        os.abort()                       # what a segfaulting library does to its process


class Raising(EchoNumpy):
    def solve(self, graph, method, options):
        raise RuntimeError("the library threw")


def test_failure_rule_allows_an_exception_and_catches_a_crash():
    AdapterContract().test_failure(Raising())
    with pytest.raises(pytest.fail.Exception, match="crashed the process: exit code -6"):
        AdapterContract().test_failure(Crashing())
