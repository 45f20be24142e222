"""The objective diagnostic (issue 27): a run's method objective at its answer and at the
clean optimum X*, so a report can tell "the solver stopped at a worse minimum of its
objective" from "the objective itself prefers a wrong answer"."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rbench import api
from rbench.graph import registry
from rbench.graph.outliers import OutlierSpec, inject
from rbench.run.record import objective_verdict
from rbench.run.spec import objective

DATASET = "synthetic:manhattan2d?n_poses=200&seed=2"


@pytest.fixture(scope="module")
def corrupted():
    return inject(registry.load_dataset(DATASET), OutlierSpec(ratio=0.3, seed=1))


def test_the_objective_is_the_kernel_on_robust_edges_and_l2_on_the_rest(corrupted):
    g = corrupted
    x2 = g.mahalanobis_sq()
    loops = g.loop_mask
    k = 1.345
    huber = np.where(np.sqrt(x2) <= k, x2, 2 * k * np.sqrt(x2) - k * k)   # rho(s), s = x²
    want = 0.5 * (huber[loops].sum() + x2[~loops].sum())
    got = objective(g, api.MethodSpec.parse("huber", threshold=k), g.poses)
    assert got == pytest.approx(want, rel=1e-12)
    cbar2 = stats.chi2.ppf(0.99, 3)                      # GNC-TLS: the TLS objective
    tls = 0.5 * (np.minimum(x2[loops], cbar2).sum() + x2[~loops].sum())
    assert objective(g, api.MethodSpec.parse("gnc-tls"), g.poses) == pytest.approx(tls, rel=1e-9)
    for name in ("sc", "max-mixture", "adaptive-barron", "pcm+huber"):
        assert objective(g, api.MethodSpec.parse(name), g.poses) is None


def test_a_stopped_solver_is_a_worse_minimum():
    """TLS stopped after one iteration from the odometry start sits where the true loop
    closures are outside the threshold: X* scores lower (the solver's fault); methods
    without a kernel objective have no diagnostic."""
    outl = OutlierSpec(ratio=0.3, seed=1)
    stopped = api.run(api.RunSpec(dataset=DATASET, outliers=outl,
                                  method=api.MethodSpec.parse("tls"),
                                  options=api.SolveOptions(max_iterations=1))).record
    assert stopped.objective_reference < stopped.objective_answer
    assert objective_verdict(stopped) == "worse-minimum"
    rec = api.run(api.RunSpec(dataset=DATASET, outliers=outl,
                              method=api.MethodSpec.parse("gnc-tls"))).record
    assert objective_verdict(rec) in ("equal", "prefers-answer", "worse-minimum")
    assert rec.objective_answer is not None and rec.objective_reference is not None
    sc = api.run(api.RunSpec(dataset=DATASET, outliers=outl,
                             method=api.MethodSpec.parse("sc"))).record
    assert sc.objective_answer is None and objective_verdict(sc) is None


def test_verdict_thresholds():
    class R:
        def __init__(self, a, r):
            self.objective_answer, self.objective_reference = a, r

    assert objective_verdict(R(10.0, 9.0)) == "worse-minimum"
    assert objective_verdict(R(9.0, 10.0)) == "prefers-answer"
    assert objective_verdict(R(10.0, 10.0 * (1 + 1e-8))) == "equal"
    assert objective_verdict(R(None, 1.0)) is None


@pytest.mark.shared_data
def test_identity_outliers_near_the_trajectory_fool_the_tls_objective(data_dir):
    """Issue 27's INTEL finding: close identity outliers (riSAM's model) at 50 % bend the
    map, and GNC-TLS's answer, 0.5 m from X*, has a lower TLS objective than X* itself --
    the objective prefers the wrong answer; no solver would do better on it."""
    rec = api.run(api.RunSpec(dataset="INTEL-sesync",
                              outliers=api.outlier_spec("risam-close", ratio=0.5, seed=0),
                              method=api.MethodSpec.parse("gnc-tls-restart"))).record
    assert rec.reference == "clean-l2-optimum" and rec.ate_trans_m > 0.3
    assert objective_verdict(rec) == "prefers-answer"
