"""rbench's ATE / RPE equal evo's APE / RPE on the same trajectories, and the TUM files
rbench writes are read by evo's own reader to the same poses.

evo conventions used (evo 1.38): ``PoseTrajectory3D.align(ref, correct_scale=False)`` is
Umeyama without scale; APE with ``PoseRelation.translation_part`` / ``rotation_angle_deg``;
RPE with ``delta=1``, ``delta_unit=Unit.frames``, ``all_pairs=False``; statistic RMSE.
"""
import json

import numpy as np
import pytest
from evo.core import metrics as em
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from rbench.numerics import lie
from rbench.graph import metrics, registry
from rbench.solve.interface import SolveOptions, get_adapter
from rbench.api import RunOutcome, RunSpec, run, write_outputs
from rbench.graph.io import trajectory
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec


def evo_traj(dim, poses, stamps):
    T = trajectory.to_se3(dim, poses)
    return PoseTrajectory3D(positions_xyz=T[:, :3], orientations_quat_wxyz=T[:, [6, 3, 4, 5]],
                            timestamps=np.asarray(stamps, float))


def evo_numbers(dim, est, ref):
    stamps = np.arange(est.shape[0], dtype=float)
    r, e = evo_traj(dim, ref, stamps), evo_traj(dim, est, stamps)
    e.align(r, correct_scale=False)
    out = {}
    for key, rel in (("ate_t", em.PoseRelation.translation_part),
                     ("ate_r", em.PoseRelation.rotation_angle_deg)):
        m = em.APE(rel)
        m.process_data((r, e))
        out[key] = m.get_statistic(em.StatisticsType.rmse)
    r, e = evo_traj(dim, ref, stamps), evo_traj(dim, est, stamps)      # RPE: unaligned
    for key, rel in (("rpe_t", em.PoseRelation.translation_part),
                     ("rpe_r", em.PoseRelation.rotation_angle_deg)):
        m = em.RPE(rel, delta=1, delta_unit=em.Unit.frames, all_pairs=False)
        m.process_data((r, e))
        out[key] = m.get_statistic(em.StatisticsType.rmse)
    return out


def noisy(dim, ref, rng, trans=0.3, rot=0.05):
    d = 3 if dim == 2 else 6
    xi = rng.normal(size=(ref.shape[0], d))
    xi[:, : dim] *= trans
    xi[:, dim:] *= rot
    A = lie.exp(dim, rng.normal(size=(1, d)))                 # an arbitrary rigid offset
    return lie.compose(dim, np.broadcast_to(A, ref.shape),
                       lie.compose(dim, ref, lie.exp(dim, xi)))


@pytest.mark.parametrize("dataset", ["manhattan2d-1k", "sphere3d-2500"])
def test_ate_and_rpe_equal_evo(dataset):
    g = registry.load_dataset(dataset)
    rng = np.random.default_rng(7)
    ref = g.ground_truth
    est = noisy(g.dim, ref, rng)
    ours_a = metrics.ate(g.dim, est, ref)
    ours_r = metrics.rpe(g.dim, est, ref)
    evo = evo_numbers(g.dim, est, ref)
    assert ours_a.trans_rmse_m == pytest.approx(evo["ate_t"], rel=1e-9)
    assert ours_a.rot_rmse_deg == pytest.approx(evo["ate_r"], rel=1e-9)
    assert ours_r.trans_rmse_m == pytest.approx(evo["rpe_t"], rel=1e-9)
    assert ours_r.rot_rmse_deg == pytest.approx(evo["rpe_r"], rel=1e-9)
    assert ours_a.trans_rmse_m > 0.1            # not a trivially zero comparison


def test_the_run_outputs_are_evo_readable_and_agree(tmp_path):
    out = run(RunSpec(outliers=OutlierSpec(ratio=0.2, seed=3),
                      method=MethodSpec.parse("gnc-tls")))
    paths = write_outputs(out, tmp_path)
    est = file_interface.read_tum_trajectory_file(paths["trajectory_tum"])
    ref = file_interface.read_tum_trajectory_file(paths["reference_tum"])
    g = out.graph
    np.testing.assert_array_equal(est.timestamps, g.ids.astype(float))
    P = trajectory.to_se3(g.dim, out.result.poses)
    np.testing.assert_allclose(est.positions_xyz, P[:, :3], rtol=0, atol=1e-15)
    est.align(ref, correct_scale=False)
    m = em.APE(em.PoseRelation.translation_part)
    m.process_data((ref, est))
    assert out.record.ate_trans_m == pytest.approx(m.get_statistic(em.StatisticsType.rmse),
                                                      rel=1e-9)
    # our reader reads what we wrote, exactly
    stamps, poses = trajectory.read_tum(paths["trajectory_tum"])
    np.testing.assert_array_equal(poses[:, :3], P[:, :3])


def test_trajectory_g2o_holds_the_optimized_poses(tmp_path):
    out = run(RunSpec(method=MethodSpec("l2"), options=SolveOptions(max_iterations=3)))
    paths = write_outputs(out, tmp_path)
    back = registry.load_dataset(paths["trajectory_g2o"])
    np.testing.assert_array_equal(back.poses, out.result.poses)
    assert back.n_edges == out.graph.n_edges
    rows = open(paths["weights"]).read().splitlines()
    assert rows[0] == "edge,from_id,to_id,kind,is_outlier,weight"
    assert len(rows) == out.graph.n_edges + 1


def test_failed_run_writes_only_the_record(tmp_path):
    ok = run(RunSpec(method=MethodSpec("l2"), options=SolveOptions(max_iterations=3)))
    rec = ok.record.replace(status="failed", message="RuntimeError: boom")
    failed = RunOutcome(rec, ok.graph)
    assert set(write_outputs(failed, tmp_path / "f")) == {"record"}
    assert json.loads((tmp_path / "f" / "record.json").read_text())["message"] == \
        "RuntimeError: boom"
