"""A record's spec is what ran (issue 22): every method x adapter pair that ``rbench methods``
marks supported, with each non-default option, is either refused with a reason
(:class:`~rbench.errors.ConfigError`, naming the option) or run -- and then the adapter's own
account of what it ran (``extra``: :func:`rbench.solve.interface.solver_account`, read back
from the library where it can be asked, and the outer loop's settings) equals the spec as
:func:`rbench.solve.driver.resolve` resolves it.  No option is accepted and ignored.

The problems are small (a 60-pose grid world, a 32-pose sphere, 30 % outliers): the point is
the account, not the optimum.  Ceres runs one subprocess per solve, so it runs a subset of
the methods (one GNC variant per schedule).  An adapter that is not available skips (Ceres
fails under RBENCH_REQUIRE_CERES=1, as in tests/test_ceres_backend.py).
"""
from __future__ import annotations

import functools
import os
import re

import pytest

from rbench.errors import ConfigError
from rbench.graph.outliers import OutlierSpec, inject
from rbench.graph.registry import load_dataset
from rbench.numerics.linsolve import available_backends
from rbench.robust.methods import GNC_VARIANTS, MethodSpec
from rbench.solve import driver
from rbench.solve.interface import ACCOUNT_KEYS, SolveOptions, discover

ADAPTERS = ("numpy", "gtsam", "g2o", "ceres")
#: a representative method of every strategy, and every GNC variant
METHODS = ("l2", "huber", "gnc-tls", "gnc-gm", *GNC_VARIANTS, "sc", "sc-sigmoid",
           "max-mixture", "adaptive-barron", "gnc-barron", "pcm+huber")
#: Ceres (a subprocess per solve): each strategy, one GNC variant per schedule and the gate
CERES_METHODS = ("l2", "huber", "gnc-tls", "gnc-gm", "gnc-tls-restart", "gnc-gm-warm",
                 "gnc-tls-fast-gate", "sc", "sc-sigmoid", "max-mixture", "adaptive-barron",
                 "gnc-barron", "pcm+huber")
#: (field, value) of SolveOptions: each non-default value (both residuals and every linear
#: solver, since which is a back-end's own differs)
SOLVER_OPTIONS = (("algorithm", "gn"), ("max_iterations", 7), ("rel_cost_tol", 1e-9),
                  ("step_tol", 1e-12), ("residual", "g2o"), ("residual", "log"),
                  ("linear_solver", "auto"), ("linear_solver", "cholmod"),
                  ("linear_solver", "scipy"))
#: (field, value) of MethodSpec: the outer loops' settings
METHOD_OPTIONS = (("gnc_step", 1.6), ("gnc_inner_iterations", 5), ("gnc_inner_tol", 1e-2),
                  ("gnc_max_outer", 4))
OPTIONS = SOLVER_OPTIONS + METHOD_OPTIONS
#: the 3D cases: a few methods and options, every adapter that runs them
METHODS_3D = ("huber", "gnc-tls", "sc", "adaptive-barron")
OPTIONS_3D = (("max_iterations", 7), ("rel_cost_tol", 1e-9), ("residual", "g2o"))


@functools.cache
def graph(dim: int):
    """The corrupted test problem of dimension ``dim``."""
    name = ("synthetic:manhattan2d?n_poses=60&seed=1" if dim == 2 else
            "synthetic:sphere3d?n_rings=4&poses_per_ring=8&seed=1")
    return inject(load_dataset(name), OutlierSpec(ratio=0.3, seed=1))


@functools.cache
def adapter(name: str):
    """The adapter, or the reason it is unavailable (as a string)."""
    la = discover().get(name)
    if la is None or la.obj is None:
        return f"{name}: {la.error if la else 'no entry point'}"
    av = la.obj.available()
    return la.obj if av.ok else f"{name}: {av.reason}"


def ready(name: str):
    a = adapter(name)
    if isinstance(a, str):
        if name != "ceres" or os.environ.get("RBENCH_REQUIRE_CERES") == "1":
            pytest.fail(a)
        pytest.skip(a)
    return a


def request(method: str, option: tuple) -> tuple[MethodSpec, SolveOptions]:
    """``method`` with ``option`` (a SolveOptions or a MethodSpec field) set."""
    field, value = option
    if field in dict(SOLVER_OPTIONS):
        return MethodSpec.parse(method), SolveOptions(**{field: value})
    return MethodSpec.parse(method, **{field: value}), SolveOptions()


def supported(name: str, methods: tuple[str, ...]) -> tuple[str, ...]:
    """The ``methods`` the adapter ``name`` runs (``rbench methods``' supported cells): only
    those are cases.  All of them while it is unavailable: its cases then skip (or fail,
    :func:`ready`) with the reason."""
    a = adapter(name)
    if isinstance(a, str):
        return methods
    return tuple(m for m in methods if driver.refusal(a, MethodSpec.parse(m)) is None)


CASES = [pytest.param(a, m, o, id=f"{a}-{m}-{o[0]}={o[1]}") for a in ADAPTERS
         for m in supported(a, CERES_METHODS if a == "ceres" else METHODS) for o in OPTIONS]
CASES_3D = [pytest.param(a, m, o, id=f"{a}-{m}-{o[0]}={o[1]}") for a in ADAPTERS
            for m in supported(a, METHODS_3D) for o in OPTIONS_3D]


def check_account(extra: dict, method: MethodSpec, resolved: SolveOptions) -> None:
    """The adapter's account equals the resolved spec: every solver key, and exactly the
    loop fields the method's strategy / schedule reads (:func:`driver.loop_fields`)."""
    missing = [k for k in ACCOUNT_KEYS if k not in extra]
    assert not missing, f"no account of {missing}"
    for k in ACCOUNT_KEYS[:-1]:
        assert extra[k] == getattr(resolved, k), (k, extra[k], getattr(resolved, k))
    used, solver = extra["linear_solver"], resolved.linear_solver
    if solver is None:                       # no such option: the library's own, named
        assert isinstance(used, str) and used
    else:
        assert used in (available_backends() if solver == "auto" else (solver,)), used
    fields = driver.loop_fields(method.inner)
    stated = {f for f in driver.LOOP_FIELDS if f in extra}
    assert stated == set(fields), (stated, fields)
    for f in fields:
        assert extra[f] == getattr(method, f), (f, extra[f], getattr(method, f))


def run_case(name: str, method_name: str, option: tuple, dim: int = 2) -> None:
    """Refused with a reason naming the option, or run and accounted for as resolved."""
    a = ready(name)
    assert driver.refusal(a, MethodSpec.parse(method_name)) is None   # CASES: supported only
    method, options = request(method_name, option)
    why = driver.refusal(a, method, options)
    if why is not None:
        assert option[0] in why, why
        assert a.supports(method, options) == why
        with pytest.raises(ConfigError, match=re.escape(why)):
            a.solve(graph(dim), method, options)
        return
    resolved = driver.resolve(a, method, options)
    r = a.solve(graph(dim), method, options)
    check_account(r.extra, method, resolved)
    field, value = option
    if value != "auto":                      # the option given is stated as given
        assert r.extra.get(field) == value, (field, r.extra.get(field))


@pytest.mark.parametrize("name, method_name, option", CASES)
def test_option_is_honoured_or_refused(name, method_name, option):
    run_case(name, method_name, option)


@pytest.mark.parametrize("name, method_name, option", CASES_3D)
def test_option_is_honoured_or_refused_3d(name, method_name, option):
    run_case(name, method_name, option, dim=3)


@pytest.mark.parametrize("name", ADAPTERS)
def test_defaults_are_accounted_for(name):
    """With every option left to the back-end, the account states the back-end's own."""
    a = ready(name)
    for method_name in ("huber", "gnc-tls"):
        method = MethodSpec.parse(method_name)
        r = a.solve(graph(2), method, SolveOptions())
        check_account(r.extra, method, driver.resolve(a, method, SolveOptions()))


@pytest.mark.parametrize("name", ("numpy", "g2o"))
@pytest.mark.parametrize("method_name", ("adaptive-barron", "gnc-tls-restart"))
def test_max_iterations_caps_every_inner_solve(name, method_name):
    """``max_iterations`` caps the outer loops' capped inner solves too (their own count,
    ``gnc_inner_iterations = 3``, is larger here): with a cap of 1 no inner solve takes
    more than one iteration, so the loop's iterations are at most its inner solves."""
    a = ready(name)
    method = MethodSpec.parse(method_name)
    r = a.solve(graph(2), method, SolveOptions(max_iterations=1))
    outer = r.extra.get("adaptive_outer_iterations", r.extra.get("gnc_outer_iterations"))
    assert r.extra["max_iterations"] == 1
    assert 0 < r.iterations <= outer + 1, (r.iterations, outer)   # + GNC's final solve


@pytest.mark.parametrize("method_name, field, value", [
    ("gnc-tls", "gnc_inner_iterations", 5), ("gnc-tls", "gnc_inner_tol", 1e-2),
    ("gnc-tls-restart", "gnc_inner_tol", 1e-2), ("gnc-tls-fast", "gnc_inner_iterations", 5),
    ("gnc-barron", "gnc_inner_iterations", 5), ("huber", "gnc_step", 1.6),
    ("sc", "gnc_max_outer", 4), ("huber", "gnc_mu0", "gate"),
    ("max-mixture", "gnc_schedule", "fast")])
def test_a_loop_field_the_method_does_not_read_is_refused(method_name, field, value):
    """On every adapter alike (the method's loop ignores it): the reason names the field
    and what the loop reads."""
    why = driver.unused_field(MethodSpec.parse(method_name, **{field: value}))
    assert why is not None and field in why and "reads" in why
