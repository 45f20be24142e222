"""Adaptive kernels (rbench.robust.adaptive): Barron's loss with α chosen from the residuals by
the truncated likelihood of Chebrolu et al. (RA-L 2021), and GNC over α -- the
normalisation against quadrature, α recovered from residuals drawn from the density itself,
the weights being the canonical barron kernel's, inlier recovery on a small corrupted graph
on every adapter that runs them, and the errors."""
import math

import numpy as np
import pytest

from rbench.solve.interface import discover
from click.testing import CliRunner
from scipy import integrate

from rbench.robust import adaptive, mapping
from rbench import api
from rbench.cli import main
from rbench.errors import ConfigError
from rbench.robust.kernels import make_kernel
from rbench.robust.methods import MethodSpec, method_matrix
from rbench.graph.outliers import OutlierSpec

GRAPH = "synthetic:manhattan2d?n=200&seed=3"


# ------------------------------------------------------------------------------ the loss
@pytest.mark.parametrize("alpha", [2.0, 1.0, 0.0, -2.0, -10.0])
def test_rho_is_the_canonical_kernels_cost(alpha):
    """½-cost of rbench's barron kernel at scale c is c²·ρ(x/c, α)."""
    c, x = 1.7, np.linspace(0.0, 30.0, 61)
    k = make_kernel("barron", c, alpha=alpha)
    np.testing.assert_allclose(c * c * adaptive.rho((x / c) ** 2, alpha), k.cost(x),
                               rtol=1e-12, atol=1e-14)


def test_rho_broadcasts_grid_by_residuals_and_takes_the_limits():
    grid = np.array([2.0, 0.0, -np.inf, 1e-9, 2.0 - 1e-9])
    u2 = np.array([0.0, 0.5, 4.0, 100.0])
    r = adaptive.rho(u2[None, :], grid[:, None])
    assert r.shape == (5, 4)
    np.testing.assert_allclose(r[0], u2 / 2)
    np.testing.assert_allclose(r[1], np.log1p(u2 / 2))
    np.testing.assert_allclose(r[2], -np.expm1(-u2 / 2))
    np.testing.assert_allclose(r[3], r[1], rtol=1e-6)       # continuous at α = 0 and 2
    np.testing.assert_allclose(r[4], r[0], rtol=1e-6)


@pytest.mark.parametrize("dof", [1, 3, 6])
@pytest.mark.parametrize("tau", [3.0, 10.0])
def test_truncated_normalisation_matches_quadrature(dof, tau):
    alphas = np.array([2.0, 1.0, 0.0, -0.5, -2.0, -10.0])
    got = adaptive.log_z(alphas, dof, tau)
    for a, lz in zip(alphas, got):
        f = lambda u: u ** (dof - 1) * math.exp(-float(adaptive.rho(u * u, a)))  # noqa: E731
        z, _ = integrate.quad(f, 0.0, tau, epsabs=0, epsrel=1e-12, limit=200)
        if dof == 1:
            z *= 2.0                                           # the paper's ∫_{−τ}^{τ}
        assert lz == pytest.approx(math.log(z), abs=1e-10)


def test_gaussian_normalisation_is_closed_form_at_alpha_2():
    # τ large: Z_1(2) = √(2π), Z_3(2) = ∫ u² e^{−u²/2} = √(π/2)
    assert adaptive.log_z(2.0, 1, 40.0)[0] == pytest.approx(0.5 * math.log(2 * math.pi))
    assert adaptive.log_z(2.0, 3, 40.0)[0] == pytest.approx(0.5 * math.log(math.pi / 2))


# ------------------------------------------------------------------------------ α estimate
def sample(alpha, dof, tau, n, rng, c=1.0):
    """Norms of d-dimensional residuals from the truncated density ∝ exp(−ρ(|r|/c, α)) on
    |r| ≤ τc, by inverse transform of the radial CDF on a fine grid."""
    u = np.linspace(0.0, tau, 200_001)
    pdf = u ** (dof - 1) * np.exp(-adaptive.rho(u * u, alpha))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(u))])
    return c * np.interp(rng.uniform(0, cdf[-1], n), cdf, u)


ALPHA_TOL = 0.3   # on 4000 residuals; the grid step is 0.05


@pytest.mark.parametrize("alpha", [2.0, 1.0, 0.0, -2.0])
@pytest.mark.parametrize("dof", [1, 3])
def test_alpha_recovered_from_its_own_distribution(alpha, dof):
    rng = np.random.default_rng(7)
    x = sample(alpha, dof, 10.0, 4000, rng, c=2.0)
    est = adaptive.estimate_alpha(x, c=2.0, dof=dof, tau=10.0)
    assert abs(est - alpha) <= ALPHA_TOL, (alpha, est)


def test_gaussian_vectors_give_alpha_2_and_cauchy_like_give_about_0():
    rng = np.random.default_rng(3)
    g = np.linalg.norm(rng.standard_normal((3000, 3)), axis=1)     # whitened 3-D inliers
    assert adaptive.estimate_alpha(g, c=1.0, dof=3) == 2.0
    # Barron's α = 0 is a Cauchy of scale √2·c: draw one (inside the truncation)
    t = np.abs(math.sqrt(2.0) * rng.standard_cauchy(20000))
    t = t[t <= 10.0][:4000]
    assert abs(adaptive.estimate_alpha(t, c=1.0, dof=1, tau=10.0)) <= ALPHA_TOL


def test_many_gross_outliers_push_alpha_down_and_empty_is_least_squares():
    rng = np.random.default_rng(5)
    x = np.concatenate([np.linalg.norm(rng.standard_normal((700, 3)), axis=1),
                        rng.uniform(50, 500, 300)])
    assert adaptive.estimate_alpha(x, c=1.0, dof=3) < 0.0
    assert adaptive.estimate_alpha(np.array([]), 1.0, 3) == 2.0


def test_nll_is_one_broadcast_and_grid_covers_the_range():
    grid = adaptive.alpha_grid(-10.0)
    assert grid[0] == -10.0 and grid[-1] == 2.0 and 0.0 in grid
    assert np.allclose(np.diff(grid), adaptive.ALPHA_STEP)
    x = np.array([0.5, 1.0, 3.0])
    nll = adaptive.negative_log_likelihood(x, 1.0, grid, 3, 10.0)
    one = [float(adaptive.rho(x ** 2, a).sum() + 3 * adaptive.log_z(a, 3, 10.0)[0])
           for a in grid[::40]]
    np.testing.assert_allclose(nll[::40], one, rtol=1e-12)


@pytest.mark.parametrize("alpha", [2.0, 0.5, 0.0, -2.0, -7.3])
def test_weights_are_barrons_irls_weights(alpha):
    x = np.linspace(0, 40, 81)
    k = make_kernel("barron", 3.0, alpha=alpha)
    np.testing.assert_array_equal(adaptive.weights(x, alpha, 3.0), k.weight(x))
    # and Barron's own IRLS weight ρ′(x)/x, normalised to w(0) = 1
    expected = ((x / 3.0) ** 2 / abs(alpha - 2) + 1) ** (alpha / 2 - 1) if alpha != 2 else 1.0
    np.testing.assert_allclose(adaptive.weights(x, alpha, 3.0), expected, rtol=1e-12)


# ------------------------------------------------------------------------------ solving
C_EXACT = 3.0   # Barron's scale for graphs with exact information (docs/methods.md "Adaptive kernels")


def solve(name, adapter="numpy", ratio=0.3, **kw):
    if name in ("adaptive-barron", "gnc-barron"):
        kw.setdefault("threshold", C_EXACT)
    spec = api.RunSpec(dataset=GRAPH, outliers=OutlierSpec(ratio=ratio, seed=1),
                       method=MethodSpec.parse(name, **kw), adapter=adapter)
    return api.run(spec)


@pytest.fixture(scope="module")
def huber_ate():
    return solve("huber").record.ate_trans_m


@pytest.mark.parametrize("adapter", ["numpy", "g2o", "gtsam"])
@pytest.mark.parametrize("name", ["adaptive-barron", "gnc-barron"])
def test_recovers_the_inlier_set_at_30_percent(name, adapter, huber_ate):
    out = solve(name, adapter)
    r = out.record
    assert r.status == "converged"
    assert r.precision == 1.0 and r.recall == 1.0
    assert r.ate_trans_m < 0.5 * huber_ate
    assert -10.0 <= r.extra["alpha_final"] <= 2.0
    if name == "gnc-barron":
        assert r.extra["alpha_final"] == -10.0
        path = [float(a) for a in r.extra["alpha_path"].split()]
        assert path[:2] == [2.0, 1.0] and path == sorted(path, reverse=True)
    # the α of every iteration is in the log and in iterations.csv
    log = out.result.log
    assert log and all(np.isfinite(rec.alpha) for rec in log)
    assert log[-1].alpha == r.extra["alpha_final"]
    assert api.artifacts(out)["iterations.csv"].splitlines()[0].endswith(",alpha")


def test_adaptive_is_as_good_as_fixed_barron():
    ad = solve("adaptive-barron").record
    for a in (0.0, -2.0):
        fixed = solve("barron", threshold=C_EXACT, params=(("alpha", a),)).record
        assert ad.ate_trans_m <= fixed.ate_trans_m * 1.05


def test_parameters_reach_the_loop():
    r = solve("gnc-barron", params=(("alpha", -4.0), ("steps", 2.0))).record
    assert r.extra["alpha_final"] == -4.0
    assert set(map(float, r.extra["alpha_path"].split())) <= {2.0, 1.0, -1.5, -4.0}
    r = solve("adaptive-barron", ratio=0.0, threshold=1.0).record
    assert r.extra["alpha_final"] >= 1.0          # no outliers: close to least squares


# ------------------------------------------------------------------------------ wiring
def test_parse_labels_and_round_trip():
    m = MethodSpec.parse("pcm+adaptive-barron", threshold=2.0, params=(("tau", 20.0),))
    assert m.label == "pcm+adaptive-barron" and m.kernel == "barron"
    assert MethodSpec.from_dict(m.to_dict()) == m
    assert m.make_kernel(3).threshold == 2.0
    assert MethodSpec.parse("gnc-barron").make_kernel(6).threshold == adaptive.DEFAULT_C
    assert {"adaptive-barron", "gnc-barron", "pcm+gnc-barron"} <= set(method_matrix(True))


def test_support_per_library():
    m = MethodSpec.parse("adaptive-barron")
    adapters = discover()              # supports() reads the declared capabilities only
    for lib in ("numpy", "g2o", "ceres", "gtsam"):
        assert adapters[lib].obj.supports(m) is True
        assert adapters[lib].obj.capabilities().support(m.strategy).how == "outer-loop"


@pytest.mark.parametrize("name,kw,match", [
    ("adaptive-barron", {"params": (("alpha_min", 3.0),)}, "alpha_min"),
    ("adaptive-barron", {"params": (("alpha_min", -math.inf),)}, "alpha_min"),
    ("adaptive-barron", {"params": (("tau", 0.5),)}, "tau"),
    ("adaptive-barron", {"params": (("steps", 3.0),)}, "takes the parameters"),
    ("gnc-barron", {"params": (("steps", 2.5),)}, "steps"),
    ("gnc-barron", {"params": (("alpha", 2.0),)}, "alpha"),
    ("gnc-barron", {"probability": 0.9}, "not a probability"),
    ("gnc-barron", {"threshold": -1.0}, "positive"),
    ("adaptive-barron", {"gnc_max_outer": 0}, ">= 1"),
])
def test_bad_parameters(name, kw, match):
    with pytest.raises(ConfigError, match=match):
        MethodSpec.parse(name, **kw)


def cli(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_cli_runs_and_rejects():
    r = cli("run", "--dataset", GRAPH, "--outliers", "0.3", "--method", "gnc-barron",
            "--threshold", "3", "--alpha", "-6", "--steps", "4", "--json")
    assert r.exit_code == 0, r.output
    assert '"alpha_final": -6.0' in r.output
    for bad in (["--method", "adaptive-barron", "--tau", "0"],
                ["--method", "gnc-barron", "--steps", "0"]):
        r = cli("run", "--dataset", GRAPH, *bad)
        assert r.exit_code == 1 and "rbench: error:" in r.output, r.output


def test_sweep_takes_the_parameters(tmp_path):
    from rbench import sweep

    p = tmp_path / "a.toml"
    p.write_text('datasets = ["manhattan2d-1k"]\nadapters = ["numpy"]\n'
                 '[[methods]]\nname = "adaptive-barron"\ntau = [10.0, 20.0]\n'
                 '[[methods]]\nname = "gnc-barron"\nalpha = -5.0\nsteps = 3\n')
    s = sweep.load(str(p))
    got = sorted((r.method.label, r.method.params) for r in s.runs)
    assert got == [("adaptive-barron", (("tau", 10.0),)), ("adaptive-barron", (("tau", 20.0),)),
                   ("gnc-barron", (("alpha", -5.0), ("steps", 3.0)))]


def test_thresholds_lists_the_adaptive_rows():
    import json

    r = cli("thresholds", "barron", "--alpha", "0", "--k", "3", "--json")
    assert r.exit_code == 0, r.output
    rows = {row["library"]: row for row in json.loads(r.stdout)["adaptive"]}
    for lib in ("g2o", "ceres", "gtsam"):
        assert rows[lib]["origin"] == "rbench-written" and "threshold=3.0" in rows[lib]["call"]
    ns: dict = {}
    exec(rows["g2o"]["imports"] + "\nspec = " + rows["g2o"]["call"], ns)
    assert ns["spec"].label == "adaptive-barron" and ns["spec"].threshold == 3.0
    assert json.loads(cli("thresholds", "huber", "--json").stdout)["adaptive"] == []
