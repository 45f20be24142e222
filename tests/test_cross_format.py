"""Datasets that exist in two formats: the loaded measurements and information agree after
conversion, or the test pins down exactly how the two files differ (and the registry keeps
them as distinct variants)."""
import numpy as np
import pytest

from rbench.numerics import lie
from rbench.graph import registry
from rbench.graph.io import parametrization as P
from rbench.graph.io.text import upper_to_matrix


def match_edges(a, b):
    """Permutation p with b's edge p[k] == a's edge k, matching (id_i, id_j, occurrence)."""
    def keys(g):
        i, j = g.ids[g.edge_i], g.ids[g.edge_j]
        order = np.lexsort((np.arange(g.n_edges), j, i))
        occ = np.zeros(g.n_edges, np.int64)
        si, sj = i[order], j[order]
        same = np.r_[False, (si[1:] == si[:-1]) & (sj[1:] == sj[:-1])]
        run = np.cumsum(~same) - 1
        starts = np.flatnonzero(~same)
        occ[order] = np.arange(g.n_edges) - starts[run]
        return list(zip(i.tolist(), j.tolist(), occ.tolist()))
    ka, kb = keys(a), keys(b)
    where = {k: n for n, k in enumerate(kb)}
    assert set(ka) == set(kb)
    return np.array([where[k] for k in ka])


def relpose_close(dim, za, zb, atol_t, atol_r):
    d = lie.log(dim, lie.between(dim, za, zb))
    assert np.abs(d[:, :dim]).max() < atol_t
    assert np.abs(d[:, dim:]).max() < atol_r


def rel_err(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def test_fr079_g2o_equals_toro_after_reordering(data_dir):
    a, b = registry.load_dataset("FR079"), registry.load_dataset("FR079-toro")
    p = match_edges(a, b)
    assert np.array_equal(p, np.arange(a.n_edges))           # same order
    relpose_close(2, a.measurements, b.measurements[p], 1e-9, 1e-9)
    assert rel_err(a.information, b.information[p]) < 1e-5   # 6-digit printing


def test_csail_g2o_is_toro_information_in_the_other_frame(data_dir):
    """CSAIL.g2o's information is CSAIL_P_toro's rotated by the measured angle:
    Omega_g2o = R(theta)^T Omega_toro R(theta); plain equality fails."""
    a, b = registry.load_dataset("CSAIL"), registry.load_dataset("CSAIL-toro")
    p = match_edges(a, b)
    relpose_close(2, a.measurements, b.measurements[p], 1e-9, 1e-9)
    R = np.zeros((a.n_edges, 3, 3))
    R[:, :2, :2] = lie.rot2(b.measurements[p, 2])
    R[:, 2, 2] = 1
    rotated = np.swapaxes(R, 1, 2) @ b.information[p] @ R
    assert rel_err(a.information, rotated) < 1e-8
    assert rel_err(a.information, b.information[p]) > 0.1


@pytest.mark.parametrize("isam, g2o, value", [
    ("manhattanOlson3500-isam", "manhattanOlson3500", 44.72135955),
    ("city10000-isam", "city10000", None)])
def test_isam_2d_g2o_copies_use_the_square_root_as_information(data_dir, isam, g2o, value):
    """Same edges (the g2o copy lists odometry first, then loops) and measurements; the g2o
    copy's information is the iSAM square root taken as information: Omega_isam equals
    R^T S^2 R with S the g2o matrix's entries (diagonal files), R the measured rotation."""
    a, b = registry.load_dataset(isam), registry.load_dataset(g2o)
    p = match_edges(a, b)
    relpose_close(2, a.measurements, b.measurements[p], 1e-9, 1e-9)
    S = b.information[p]
    offdiag = S - np.einsum("mii->mi", S)[:, :, None] * np.eye(3)
    assert np.abs(offdiag).max() == 0                          # diagonal files
    squared = S @ S                                             # S^T S for diagonal S
    J = P.isam_jacobian(2, a.measurements)
    np.testing.assert_allclose(a.information, np.swapaxes(J, 1, 2) @ squared @ J,
                               rtol=1e-9, atol=1e-9)
    if value is not None:
        assert np.allclose(np.einsum("mii->mi", S), value)


def old_g2o_euler_to_quat_jacobian(rpy):
    """d(roll, pitch, yaw)/d(qx, qy, qz) at the measured quaternion, as g2o's old
    EdgeSE3Euler reader computed it: central differences of +-1e-6 on one vector
    component, then renormalize (the converter that produced sphere2500.g2o)."""
    q = lie.rotmat_to_quat(lie.euler_to_rotmat(rpy[:, 0], rpy[:, 1], rpy[:, 2]))
    J = np.zeros((rpy.shape[0], 3, 3))
    for c in range(3):
        dq = np.zeros(4)
        dq[c] = 1e-6
        e = [lie.rotmat_to_euler(lie.quat_to_rotmat(q + s * dq)) for s in (1, -1)]
        J[:, :, c] = lie.wrap_angle(e[0] - e[1]) / 2e-6
    return J


def test_sphere2500_g2o_is_the_old_g2o_euler_conversion(data_dir):
    """sphere2500.g2o = sphere2500.txt with edges reordered (odometry, then loops), the
    same measurements, and information Jq^T Omega_txt Jq with Omega_txt the txt numbers
    *as information* and Jq old g2o's d(rpy)/d(q_vec) -- not 4x the Euler information and
    not the iSAM square root.  rbench therefore loads two different problems."""
    a, b = registry.load_dataset("sphere2500"), registry.load_dataset("sphere2500-g2o")
    p = match_edges(a, b)
    relpose_close(3, a.measurements, b.measurements[p], 1e-9, 2e-6)
    rows = [ln.split() for ln in (data_dir / "sphere2500.txt").read_text().splitlines()
            if ln.startswith("EDGE3")]
    txt = np.array([r[3:] for r in rows], float)
    omega_txt = upper_to_matrix(txt[:, 6:], 6)
    J = np.zeros((a.n_edges, 6, 6))
    J[:, :3, :3] = np.eye(3)
    J[:, 3:, 3:] = old_g2o_euler_to_quat_jacobian(txt[:, 3:6])
    expected = np.swapaxes(J, 1, 2) @ omega_txt @ J
    g2o_file = P.from_tangent(b.information[p], 3, "g2o")
    assert rel_err(g2o_file, expected) < 2e-5
    four_times = omega_txt.copy()
    four_times[:, 3:, 3:] *= 4                       # "rotation information = 4x Euler's"
    assert rel_err(g2o_file, four_times) > 0.05
