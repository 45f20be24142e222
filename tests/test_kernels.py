"""Tests of the canonical robust kernels (rbench.robust.kernels).

The closed-form table of docs/kernel-conventions.md §2 is written out again here,
independently of the implementation (in x, ½-convention), and thresholds are never 1 so
that a k versus k² mix-up cannot pass.
"""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, stats

from rbench.robust import kernels
from rbench.errors import ConfigError, RbenchError
from rbench.robust.kernels import KERNELS, Kernel, make_kernel, threshold_from_probability

THRESHOLDS = (1.3, 2.7)
BETAS = (0.7, 2.2)             # tolerant β, squared units
ALPHAS = (-math.inf, -1e9, -4.0, -2.0, -1.0, -0.3, 0.0, 0.5, 1.0, 1.7, 2.0, 3.0)
X = np.linspace(0.0, 20.0, 2001)


def _cases():
    """(name, threshold, params) for every kernel and several thresholds."""
    out = [("l2", 1.0, {})]
    for name in KERNELS:
        if name == "l2":
            continue
        for k in THRESHOLDS:
            if name == "tolerant":
                out += [(name, k, {"beta": b}) for b in BETAS]
            elif name == "barron":
                out += [(name, k, {"alpha": a}) for a in ALPHAS]
            else:
                out.append((name, k, {}))
    return out


CASES = _cases()
IDS = [f"{n}-{k}-{'-'.join(f'{p}{v}' for p, v in ps.items())}" for n, k, ps in CASES]


def _kernel(name, k, params):
    return make_kernel(name, None if name == "l2" else k, **params)


def _kinks(name, k):
    """Non-differentiable points in s (where ρ″ or ρ′ jumps)."""
    if name in ("huber", "tls", "l2-deadzone"):
        return [k * k]
    if name == "dcs":
        return [k]
    if name == "tukey":          # ρ″ is continuous there, but ρ‴ jumps
        return [k * k]
    return []


# -- independent closed-form table (docs/kernel-conventions.md §2), in x, ½-convention --------
def table(name, k, x, beta=None, alpha=None):
    """(w(x), ρ_½(x)) from the §2 table (and Barron 2019 for barron)."""
    x = np.asarray(x, float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if name == "l2":
            return np.ones_like(x), 0.5 * x**2
        if name == "huber":
            w = np.where(x <= k, 1.0, k / x)
            return w, np.where(x <= k, 0.5 * x**2, k * (x - k / 2))
        if name == "cauchy":
            return 1 / (1 + x**2 / k**2), 0.5 * k**2 * np.log(1 + x**2 / k**2)
        if name == "geman-mcclure":
            return k**4 / (k**2 + x**2) ** 2, 0.5 * k**2 * x**2 / (k**2 + x**2)
        if name == "tukey":
            w = np.where(x <= k, (1 - x**2 / k**2) ** 2, 0.0)
            c = np.where(x <= k, k**2 / 6 * (1 - (1 - x**2 / k**2) ** 3), k**2 / 6)
            return w, c
        if name == "welsch":
            return np.exp(-x**2 / k**2), 0.5 * k**2 * (1 - np.exp(-x**2 / k**2))
        if name == "fair":
            return 1 / (1 + x / k), k**2 * (x / k - np.log(1 + x / k))
        if name == "pseudo-huber":
            return 1 / np.sqrt(1 + x**2 / k**2), k**2 * (np.sqrt(1 + x**2 / k**2) - 1)
        if name == "dcs":
            phi = k
            w = np.minimum(1.0, (2 * phi / (phi + x**2)) ** 2)
            c = np.where(x**2 <= phi, 0.5 * x**2, 1.5 * phi - 2 * phi**2 / (phi + x**2))
            return w, c
        if name == "tls":
            return np.where(x <= k, 1.0, 0.0), 0.5 * np.minimum(x**2, k**2)
        if name == "l2-deadzone":
            return np.where(x <= k, 0.0, 1 - k / x), 0.5 * np.maximum(0.0, x - k) ** 2
        if name == "arctan":
            return 1 / (1 + x**4 / k**4), 0.5 * k**2 * np.arctan(x**2 / k**2)
        if name == "tolerant":
            w = 1 / (1 + np.exp(-(x**2 - k**2) / beta))
            c = 0.5 * (beta * np.log(1 + np.exp((x**2 - k**2) / beta))
                       - beta * np.log(1 + np.exp(-k**2 / beta)))
            return w, c
        if name == "barron":
            c, a, z = k, alpha, (x / k) ** 2
            if a == 2:
                return np.ones_like(x), 0.5 * x**2
            if a == 0:
                return 1 / (1 + z / 2), c**2 * np.log(1 + z / 2)
            if a == -math.inf:
                return np.exp(-z / 2), c**2 * (1 - np.exp(-z / 2))
            d = abs(a - 2)
            # (z/d + 1)^p written as exp(p·log1p(z/d)): the naive power loses 8 digits
            # at α = −1e9 (1 + tiny raised to a huge power)
            lg = np.log1p(z / d)
            w = np.exp((a / 2 - 1) * lg)
            return w, c**2 * d / a * np.expm1(a / 2 * lg)
    raise AssertionError(name)


# ---------------------------------------------------------------------------------------
def test_registry_complete():
    assert set(KERNELS) == {
        "l2", "huber", "cauchy", "geman-mcclure", "tukey", "welsch", "fair",
        "pseudo-huber", "dcs", "tls", "l2-deadzone", "arctan", "tolerant", "barron"}
    for name, info in KERNELS.items():
        assert info.name == name
        assert info.units in ("sigma", "squared")
        assert info.formula and info.paper and info.default_reason
        assert len(info.extra_param_units) == len(info.extra_params)
    assert KERNELS["dcs"].units == "squared"
    assert KERNELS["tolerant"].extra_params == ("beta",)
    assert KERNELS["barron"].extra_params == ("alpha",)
    assert {n for n, i in KERNELS.items() if i.zero_weight} == {"tls", "tukey", "l2-deadzone"}
    assert KERNELS["tls"].default is None and KERNELS["tls"].default_probability == 0.99
    assert not KERNELS["huber"].redescending and KERNELS["tukey"].redescending


def test_core_module_imports_no_backend():
    tree = ast.parse(Path(kernels.__file__).read_text())
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module.split(".")[0])
    assert mods <= {"__future__", "difflib", "math", "dataclasses", "typing", "numpy",
                    "scipy", "rbench"}


@pytest.mark.parametrize("name,k,params", CASES, ids=IDS)
def test_weights_and_costs_match_table(name, k, params):
    kern = _kernel(name, k, params)
    xs = np.concatenate([X, [k, np.nextafter(k, 0), np.nextafter(k, np.inf)]])
    if name == "dcs":
        xs = np.concatenate([xs, [math.sqrt(k) * (1 - 1e-12), math.sqrt(k) * (1 + 1e-12)]])
    w_ref, c_ref = table(name, k, xs, **params)
    np.testing.assert_allclose(kern.weight(xs), w_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kern.cost(xs), c_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,k,params", CASES, ids=IDS)
def test_rho_rows_and_conventions(name, k, params):
    kern = _kernel(name, k, params)
    s = X**2
    r = kern.rho(s)
    assert r.shape == (3, s.size)
    np.testing.assert_array_equal(kern.weight(X), r[1])
    np.testing.assert_array_equal(kern.cost(X), 0.5 * r[0])
    ro = kern.rho(s, cost_only=True)
    np.testing.assert_array_equal(ro[0], r[0])
    assert np.isnan(ro[1:]).all()
    assert np.isfinite(r).all()
    assert r[0, 0] == 0.0                                    # ρ(0) = 0
    # scalar and N-d input keep their shape
    assert kern.rho(2.0).shape == (3,)
    assert kern.rho(np.ones((2, 4))).shape == (3, 2, 4)


@pytest.mark.parametrize("name,k,params", CASES, ids=IDS)
def test_derivatives_finite_difference_in_s(name, k, params):
    kern = _kernel(name, k, params)
    xs = np.linspace(0.05, 8.0, 400)
    s = xs**2
    for kink in _kinks(name, k):
        s = s[np.abs(s - kink) > 1e-3 * kink]
    h = 1e-6 * (1.0 + s)
    r = kern.rho(s)
    rp, rm = kern.rho(s + h), kern.rho(s - h)
    np.testing.assert_allclose((rp[0] - rm[0]) / (2 * h), r[1], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose((rp[1] - rm[1]) / (2 * h), r[2], rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("name,k,params", CASES, ids=IDS)
def test_influence_is_derivative_of_half_cost(name, k, params):
    """ρ_½′(x) = w(x)·x (the issue's ρ′ = w·x check)."""
    kern = _kernel(name, k, params)
    x = np.linspace(0.05, 8.0, 400)
    kinks_x = [math.sqrt(q) for q in _kinks(name, k)]
    for kx in kinks_x:
        x = x[np.abs(x - kx) > 1e-3 * kx]
    h = 1e-6 * (1.0 + x)
    dcost = (kern.cost(x + h) - kern.cost(x - h)) / (2 * h)
    np.testing.assert_allclose(dcost, kern.weight(x) * x, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("name,k,params", CASES, ids=IDS)
def test_outlier_kernels_unit_weight_at_zero(name, k, params):
    kern = _kernel(name, k, params)
    if name in ("tolerant", "l2-deadzone"):
        assert not kern.info.outlier_kernel
        assert kern.weight(0.0) < 1.0
        assert kern.weight(50.0) > kern.weight(0.0)
        return
    assert kern.weight(0.0) == 1.0
    w = kern.weight(X)
    if not (name == "barron" and params["alpha"] > 2):
        assert (w <= 1.0).all() and (w >= 0.0).all()
        assert (np.diff(w) <= 1e-15).all()                   # non-increasing


@pytest.mark.parametrize("name,k,params", [c for c in CASES if c[0] != "l2"],
                         ids=[i for c, i in zip(CASES, IDS) if c[0] != "l2"])
def test_scaling_wrapper_is_exact(name, k, params):
    kern = _kernel(name, k, params)
    q = kern.scale
    assert q == (k if KERNELS[name].units == "squared" else k * k)
    unit_params = dict(params)
    if name == "tolerant":
        unit_params["beta"] = params["beta"] / q
    unit = make_kernel(name, 1.0, **unit_params)
    s = X[1:] ** 2 * 1.0000001                              # avoid exact boundary hits
    r, r1 = kern.rho(s), unit.rho(s / q)
    np.testing.assert_allclose(r[0], q * r1[0], rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(r[1], r1[1], rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(r[2], r1[2] / q, rtol=1e-13, atol=1e-300)
    if KERNELS[name].units == "sigma":
        x = X[1:] * 1.0000001
        np.testing.assert_allclose(kern.weight(x), unit.weight(x / k), rtol=1e-12,
                                   atol=1e-300)
        np.testing.assert_allclose(kern.cost(x), k * k * unit.cost(x / k), rtol=1e-12,
                                   atol=1e-300)


@pytest.mark.parametrize("cbar", [1.3, 2.7, threshold_from_probability("tls", 0.99, 3)])
def test_tls_boundary_inclusive(cbar):
    t = make_kernel("tls", cbar)
    assert t.weight(cbar) == 1.0
    assert t.weight(np.nextafter(cbar, 0)) == 1.0
    assert t.weight(np.nextafter(cbar, np.inf)) == 0.0
    assert t.rho(cbar * cbar)[2] == 0.0
    # cost is continuous through the jump of the weight
    assert t.cost(np.nextafter(cbar, np.inf)) == pytest.approx(0.5 * cbar**2, rel=1e-15)


def test_other_boundaries_use_inner_one_sided_values():
    k = 2.7
    h = make_kernel("huber", k).rho(k * k)
    assert h[1] == 1.0 and h[2] == 0.0
    d = make_kernel("l2-deadzone", k).rho(k * k)
    assert d[0] == 0.0 and d[1] == 0.0 and d[2] == 0.0
    t = make_kernel("tukey", k).rho(k * k)
    assert t[1] == 0.0 and t[2] == 0.0
    assert make_kernel("tukey", k).weight(np.nextafter(k, 0)) > 0.0
    phi = 2.7
    dc = make_kernel("dcs", phi).rho(phi)
    assert dc[0] == phi and dc[1] == 1.0 and dc[2] == 0.0


@pytest.mark.parametrize("phi", [1.3, 2.7])
def test_dcs_threshold_in_squared_units(phi):
    dcs = make_kernel("dcs", phi)
    assert dcs.threshold == phi and dcs.scale == phi
    # the branch switches at s = Φ exactly (ρ″ jumps from 0 to −1/Φ; w is continuous)
    r = dcs.rho(np.array([phi, np.nextafter(phi, np.inf), phi * (1 + 1e-9)]))
    assert r[1, 0] == 1.0 and r[2, 0] == 0.0
    assert r[2, 1] == pytest.approx(-1.0 / phi)
    assert r[1, 2] < 1.0
    root = math.sqrt(phi)
    assert dcs.weight(root * (1 - 1e-9)) == 1.0
    assert dcs.weight(root * (1 + 1e-6)) < 1.0
    # taking Φ in σ units would move the switch from x = √Φ to x = Φ
    assert dcs.weight(min(root, phi) * 0.999) == 1.0
    assert dcs.weight(max(root, phi) * 1.001) < 1.0
    for x in (3.0, 7.5):
        assert dcs.weight(x) == pytest.approx((2 * phi / (phi + x * x)) ** 2, rel=1e-14)


class TestBarron:
    c = 1.7
    x = np.linspace(0.0, 20.0, 801)

    def rho(self, alpha, x=None):
        x = self.x if x is None else x
        return make_kernel("barron", self.c, alpha=alpha).rho(x**2)

    def test_alpha_2_is_l2(self):
        np.testing.assert_allclose(self.rho(2.0), make_kernel("l2").rho(self.x**2),
                                   rtol=1e-15, atol=0)

    def test_alpha_0_is_cauchy_with_c_sqrt2(self):
        cauchy = make_kernel("cauchy", self.c * math.sqrt(2)).rho(self.x**2)
        np.testing.assert_allclose(self.rho(0.0), cauchy, rtol=1e-12, atol=1e-14)
        w = make_kernel("barron", self.c, alpha=0.0).weight(self.x)
        np.testing.assert_allclose(w, 1 / (1 + self.x**2 / (2 * self.c**2)), atol=1e-15)

    def test_alpha_minus_inf_is_welsch_with_c_sqrt2(self):
        welsch = make_kernel("welsch", self.c * math.sqrt(2)).rho(self.x**2)
        np.testing.assert_allclose(self.rho(-math.inf), welsch, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(self.rho(-1e9), welsch, rtol=1e-6, atol=1e-8)

    def test_alpha_1_is_pseudo_huber_and_minus_2_is_gm(self):
        ph = make_kernel("pseudo-huber", self.c).rho(self.x**2)
        np.testing.assert_allclose(self.rho(1.0), ph, rtol=1e-12, atol=1e-14)
        gm = make_kernel("geman-mcclure", 2 * self.c).rho(self.x**2)
        np.testing.assert_allclose(self.rho(-2.0), gm, rtol=1e-12, atol=1e-14)

    @pytest.mark.parametrize("alpha0", [0.0, 2.0])
    @pytest.mark.parametrize("eps", [1e-8, -1e-8, 1e-10, -1e-10])
    def test_continuous_around_special_alphas(self, alpha0, eps):
        ref, near = self.rho(alpha0), self.rho(alpha0 + eps)
        np.testing.assert_allclose(near[:2], ref[:2], rtol=1e-6, atol=1e-6)
        # ρ″ at s = 0 jumps at α = 2 (−½ for α < 2, 0 at 2); compare away from 0
        np.testing.assert_allclose(near[2, 5:], ref[2, 5:], rtol=1e-6, atol=1e-6)

    def test_weight_formula_and_redescending(self):
        for a in (-3.0, 0.5, 3.0):
            d = abs(a - 2)
            ref = ((self.x / self.c) ** 2 / d + 1) ** (a / 2 - 1)
            w = make_kernel("barron", self.c, alpha=a).weight(self.x)
            np.testing.assert_allclose(w, ref, rtol=1e-13, atol=1e-15)
        assert make_kernel("barron", alpha=0.5).redescending
        assert not make_kernel("barron", alpha=1.0).redescending

    def test_alpha_plus_inf(self):
        x = np.linspace(0, 5, 51)
        r = self.rho(math.inf, x)
        np.testing.assert_allclose(r[1], np.exp(x**2 / (2 * self.c**2)), rtol=1e-14)
        np.testing.assert_allclose(self.rho(1e8, x), r, rtol=1e-6)


# -- 95% asymptotic efficiency of the defaults -----------------------------------------
def _are(kern):
    """ARE = E[ψ′]² / E[ψ²] under N(0, 1), ψ(x) = w(x)·x, ψ′(x) = ρ′(s) + 2sρ″(s)."""
    phi = stats.norm.pdf

    def dpsi(x):
        r = kern.rho(x * x)
        return r[1] + 2 * x * x * r[2]

    def psi2(x):
        return (kern.weight(x) * x) ** 2

    pts = [kern.threshold] if kern.name in ("huber", "tukey") else None
    opts = dict(epsabs=1e-13, epsrel=1e-12, limit=200, points=pts)
    e_dpsi = 2 * integrate.quad(lambda x: dpsi(x) * phi(x), 0, 12, **opts)[0]
    e_psi2 = 2 * integrate.quad(lambda x: psi2(x) * phi(x), 0, 12, **opts)[0]
    return e_dpsi**2 / e_psi2


@pytest.mark.parametrize("name,value", [
    ("huber", 1.345), ("cauchy", 2.3849), ("geman-mcclure", 3.787419), ("tukey", 4.6851),
    ("welsch", 2.9846), ("fair", 1.3998), ("pseudo-huber", 1.287099), ("arctan", 2.571401)])
def test_default_has_95_percent_efficiency(name, value):
    kern = make_kernel(name)
    assert kern.threshold == value == KERNELS[name].default
    assert abs(_are(kern) - 0.95) < 2e-3
    # the hard-coded numerical constants are accurate to much better than that
    if name in ("geman-mcclure", "pseudo-huber", "arctan"):
        assert abs(_are(kern) - 0.95) < 1e-6


def test_gm_gtsam_default_is_far_less_efficient():
    assert _are(make_kernel("geman-mcclure", 1.0)) < 0.6


def test_other_defaults():
    assert make_kernel("dcs").threshold == 1.0
    assert make_kernel("l2-deadzone").threshold == 1.0
    assert make_kernel("barron", alpha=0.0).threshold == 1.0
    # tls: chi2 0.99 quantile of the edge dimension (GTSAM GNC, docs/kernel-conventions.md §4)
    for dof, cbar in [(1, 2.576), (2, 3.035), (3, 3.368), (6, 4.100)]:
        assert make_kernel("tls", dof=dof).threshold == pytest.approx(cbar, abs=5e-4)


# -- probability thresholds ------------------------------------------------------------
def test_probability_thresholds():
    q = stats.chi2.ppf(0.99, 3)
    assert q == pytest.approx(11.3449, abs=1e-4)
    assert make_kernel("huber", probability=0.99, dof=3).threshold == pytest.approx(
        math.sqrt(11.3449), abs=1e-5)
    assert threshold_from_probability("tls", 0.99, 3) == math.sqrt(q)
    assert threshold_from_probability("dcs", 0.99, 3) == q           # squared units
    assert make_kernel("dcs", probability=0.99, dof=3).threshold == q
    tol = make_kernel("tolerant", probability=0.9, dof=2, beta=0.5)
    assert tol.threshold == math.sqrt(stats.chi2.ppf(0.9, 2))
    assert make_kernel("tls", probability=0.95, dof=3).threshold == pytest.approx(
        math.sqrt(stats.chi2.ppf(0.95, 3)))


# -- API, names, errors ------------------------------------------------------------------
def test_names_and_aliases():
    assert make_kernel("Geman_McClure", 2.0).name == "geman-mcclure"
    assert make_kernel("GM", 2.0).name == "geman-mcclure"
    assert make_kernel("soft_l1", 2.0).name == "pseudo-huber"
    assert make_kernel("Saturated", 2.0).name == "tls"
    assert make_kernel("L2").threshold == 1.0


def test_kernel_value_object():
    a = make_kernel("barron", 2.0, alpha=1)
    b = Kernel("barron", 2, (("alpha", 1.0),))
    assert a == b and hash(a) == hash(b)
    assert a.params == (("alpha", 1.0),) and isinstance(a.threshold, float)
    assert a != make_kernel("barron", 2.0, alpha=0.5)
    assert str(make_kernel("dcs", 2.0)) == "dcs(Φ=2σ²)"
    assert "huber" in str(make_kernel("huber"))


def test_fair_second_derivative_finite_at_zero():
    r = make_kernel("fair", 1.3).rho(np.array([0.0]))
    assert np.isfinite(r).all() and r[2, 0] < 0
    assert r[1, 0] + 2 * 0.0 * r[2, 0] == 1.0


def test_negative_s_rejected():
    with pytest.raises(ValueError):
        make_kernel("huber").rho([-1.0])


@pytest.mark.parametrize("call,match", [
    (lambda: make_kernel("huber", 1.0, probability=0.9, dof=3), "not both"),
    (lambda: make_kernel("hubre"), "huber"),
    (lambda: make_kernel("nonsense"), "Known kernels: l2, huber"),
    (lambda: make_kernel("huber", 0.0), "positive"),
    (lambda: make_kernel("huber", -1.3), "positive"),
    (lambda: make_kernel("huber", math.nan), "positive"),
    (lambda: make_kernel("huber", math.inf), "positive"),
    (lambda: make_kernel("huber", "abc"), "number"),
    (lambda: make_kernel("huber", alpha=1.0), "no parameter"),
    (lambda: make_kernel("tolerant", 2.0), "beta"),
    (lambda: make_kernel("tolerant", 2.0, beta=-1.0), "positive"),
    (lambda: make_kernel("tolerant", beta=1.0), "no default"),
    (lambda: make_kernel("barron", 1.0), "alpha"),
    (lambda: make_kernel("barron", 1.0, alpha=math.nan), "NaN"),
    (lambda: make_kernel("barron", 1.0, alpha=1.0, beta=1.0), "no parameter"),
    (lambda: make_kernel("huber", probability=0.9), "dof"),
    (lambda: make_kernel("huber", probability=0.0, dof=3), r"\(0, 1\)"),
    (lambda: make_kernel("huber", probability=1.0, dof=3), r"\(0, 1\)"),
    (lambda: make_kernel("huber", probability=0.9, dof=0), "dof"),
    (lambda: make_kernel("huber", probability=0.9, dof=2.5), "dof"),
    (lambda: make_kernel("tls"), "dof"),
    (lambda: make_kernel("l2", 2.0), "no threshold"),
    (lambda: threshold_from_probability("l2", 0.9, 3), "no threshold"),
    (lambda: threshold_from_probability("dsc", 0.9, 3), "dcs"),
    (lambda: Kernel("Huber", 1.3), "canonical"),
    (lambda: Kernel("huber", 1.3, (("alpha", 1.0),)), "no parameter"),
])
def test_errors(call, match):
    with pytest.raises(ConfigError, match=match) as ei:
        call()
    assert isinstance(ei.value, RbenchError)
