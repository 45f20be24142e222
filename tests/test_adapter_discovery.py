"""Adapters are discovered through the rbench.adapters entry-point group; broken plugins
are reported, not raised."""
from importlib.metadata import EntryPoint

import pytest

from rbench.solve.interface import AdapterUnavailable, discover, get_adapter
from rbench.errors import ConfigError

GROUP = "rbench.adapters"


class NotAnAdapter:
    pass


class Unavailable:
    name = "down"

    def available(self):
        from rbench.solve.interface import Availability
        return Availability(False, "libfoo is not installed; pip install foo")

    def capabilities(self):
        raise AssertionError

    def problem(self, job):
        raise AssertionError

    def supports(self, method):
        return True

    def solve(self, graph, method, options):
        raise AssertionError


def test_broken_plugins_are_reported():
    eps = [EntryPoint("numpy", "adapters.numpy_irls.adapter:NumpyAdapter", GROUP),
           EntryPoint("missing", "no_such_module:Thing", GROUP),
           EntryPoint("bad", f"{__name__}:NotAnAdapter", GROUP),
           EntryPoint("down", f"{__name__}:Unavailable", GROUP),
           EntryPoint("misnamed", f"{__name__}:Unavailable", GROUP)]
    found = discover(eps)
    assert found["numpy"].obj is not None
    assert "failed to load" in found["missing"].error
    assert "does not implement" in found["bad"].error
    assert "names adapter 'down'" in found["misnamed"].error
    with pytest.raises(AdapterUnavailable, match="libfoo is not installed"):
        get_adapter("down", eps)
    with pytest.raises(ConfigError, match="unknown adapter 'x'"):
        get_adapter("x", eps)
