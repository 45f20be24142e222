"""Every dataset of the data folder's MANIFEST.md and every pose-graph file of the gtsam
wheel loads, with the manifest's vertex / edge / loop-closure counts."""
import re

import numpy as np
import pytest
from scipy import stats

from rbench.graph import io, registry
from rbench.numerics import lie
from rbench.graph.io import parametrization
from rbench.errors import FormatError
from rbench.graph.io.groundtruth import load_ground_truth

UNTAGGED = ("ground truth, untagged",)


def manifest_rows(data_dir, table):
    text = (data_dir / "MANIFEST.md").read_text()
    part = text.split("## Table 1")[1] if table == 1 else text.split("## Table 2")[1]
    part = part.split("\n## ")[0]
    rows = []
    for line in part.splitlines():
        if not line.startswith("| ") or line.startswith("| file") or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows.append(cells)
    assert rows, f"no rows parsed from MANIFEST table {table}"
    return rows


def registry_read_options(file_name):
    for e in registry.load_registry().values():
        if e.source is not None and e.source.file == file_name:
            return e.read
    return {}


def test_manifest_table1_counts(data_dir):
    rows = manifest_rows(data_dir, 1)
    checked = 0
    for c in rows:
        fname, fmt = c[0], c[2]
        if fmt.startswith(UNTAGGED):
            continue
        v, e, loops, pe = int(c[3]), int(c[4]), int(c[5]), int(c[6] or 0)
        g = io.load(data_dir / fname, **registry_read_options(fname))
        assert g.n_poses == (v if v else pe), fname
        assert g.n_edges == e, fname
        assert g.n_loops == loops, fname
        assert g.dim == int(c[1][0]), fname
        checked += 1
    assert checked >= 45


def test_manifest_table2_counts(data_dir, gtsam_data):
    rows = manifest_rows(data_dir, 2)
    checked = 0
    for c in rows:
        fname, fmt = c[0], c[2]
        v, e, loops = int(c[3]), int(c[4]), int(c[5])
        path = gtsam_data / fname
        if fname == "T1_city10000_04.txt":
            # multi-hypothesis format (EDGE2 i 1 j 0 k m1 [m2]): not a pose graph rbench
            # reads; it must fail clearly, on its first line
            with pytest.raises(FormatError, match=r":1: EDGE2 needs 11 fields"):
                io.load(path)
            continue
        if fmt.startswith("untagged"):
            continue
        g = io.load(path, skip_unknown=True)
        if v:
            assert g.n_poses == v, fname
        assert g.n_edges == e, fname
        assert g.n_loops == loops, fname
        checked += 1
    assert checked >= 17


def test_registry_entries_match_their_files(data_dir):
    """Every registry variant available here loads with the registry's counts and its
    ground truth attached; sha256 are verified by the lookup itself."""
    seen = 0
    for e in registry.load_registry().values():
        if e.synthetic:
            continue
        assert registry.availability(e) in ("data-path", "gtsam"), e.name
        g = registry.load_entry(e)
        assert (g.n_edges, g.n_loops) == (e.edges, e.loops), e.name
        if e.poses:
            assert g.n_poses == e.poses, e.name
        assert (g.ground_truth is not None) == bool(e.ground_truth), e.name
        seen += 1
    assert seen >= 50


ISAM_AND_G2O_COPY = [("manhattanOlson3500-isam", "manhattanOlson3500"),
                     ("city10000-isam", "city10000"), ("sphere2500", "sphere2500-g2o")]


@pytest.mark.parametrize("isam, g2o_copy", ISAM_AND_G2O_COPY)
def test_isam_files_state_square_root_information(data_dir, isam, g2o_copy):
    """Read as square-root information (with iSAM's error Jacobian), the iSAM files'
    whitened residuals at the noise-free ground truth are chi2(d) distributed.  Their g2o
    copies carry the same numbers as information, so there the residuals are far smaller
    (a different problem: the registry keeps them as separate variants)."""
    g = registry.load_dataset(isam)
    x2 = g.mahalanobis_sq(g.ground_truth)
    d = g.tangent_dim
    assert stats.kstest(x2, stats.chi2(d).cdf).pvalue > 0.01
    assert abs(np.median(x2) / stats.chi2(d).median() - 1) < 0.05
    c = registry.load_dataset(g2o_copy)
    assert np.median(c.mahalanobis_sq(c.ground_truth)) < 0.2 * stats.chi2(d).median()


def test_isam_3d_needs_the_euler_rate_jacobian(data_dir):
    """Without J = blockdiag(R_Z, W(roll, pitch)) the sphere2500 residuals do not fit."""
    g = registry.load_dataset("sphere2500")
    rows = [ln.split() for ln in (data_dir / "sphere2500.txt").read_text().splitlines()
            if ln.startswith("EDGE3")]
    plain = parametrization.sqrt_upper_to_information(np.array([r[9:] for r in rows], float), 6)
    r = g.residuals(g.ground_truth)
    x2_plain = np.einsum("ei,eij,ej->e", r, plain, r)
    x2 = np.einsum("ei,eij,ej->e", r, g.information, r)
    ks_plain = stats.kstest(x2_plain, stats.chi2(6).cdf)
    ks = stats.kstest(x2, stats.chi2(6).cdf)
    assert ks.pvalue > 0.05 and ks_plain.pvalue < 0.01 and ks.statistic < ks_plain.statistic


@pytest.mark.parametrize("name", ["M3500", "ring", "ringCity"])
def test_ground_truth_explains_the_measurements(data_dir, name):
    """At the attached ground truth the edges' whitened residuals are much smaller than
    at a perturbed trajectory (the files' information is conservative, so no chi2 test)."""
    g = registry.load_dataset(name)
    assert g.ground_truth is not None
    x2 = g.mahalanobis_sq(g.ground_truth)
    rng = np.random.default_rng(0)
    noise = rng.normal(scale=0.05, size=(g.n_poses, g.tangent_dim))
    perturbed = lie.compose(g.dim, g.ground_truth, lie.exp(g.dim, noise))
    assert np.median(g.mahalanobis_sq(perturbed)) > 5 * np.median(x2)


def test_ground_truth_sources_agree(data_dir, gtsam_data):
    """The three Manhattan ground truths and the two City10000 ones are the same
    trajectory; gtsam's ISAM2_GT_city10000.txt is rounded to ~4 mm."""
    g = io.load(data_dir / "manhattanOlson3500.g2o")
    a = load_ground_truth(data_dir / "manhattanOlson3500_nodes_groundTruth.dat", g, "pose-table")
    b = load_ground_truth(data_dir / "manhattanOlson3500_groundtruth.txt", g, "graph")
    c = load_ground_truth(data_dir / "manhattanOlson3500_edges_groundTruth.dat", g, "edge-table")
    for other in (b, c):  # chaining 3500 edges printed to ~6 digits drifts by a few mm
        d = lie.se2_between(a, other)
        assert np.abs(d[:, :2]).max() < 5e-3 and np.abs(d[:, 2]).max() < 1e-3
    g = io.load(data_dir / "city10000.g2o")
    a = load_ground_truth(data_dir / "city10000_groundtruth.txt", g, "graph")
    b = load_ground_truth(gtsam_data / "ISAM2_GT_city10000.txt", g, "pose-table")
    d = lie.se2_between(a, b)
    assert np.abs(d[:, :2]).max() < 5e-3 and np.abs(d[:, 2]).max() < 1e-3


def test_toro_dialects_detected(data_dir, gtsam_data):
    expected = {data_dir / "w10000.graph": "toro", data_dir / "FR079_P_toro.graph": "toro",
                data_dir / "CSAIL_P_toro.graph": "toro", data_dir / "FRH_P_toro.graph": "toro",
                data_dir / "city10000.txt": "isam", data_dir / "manhattanOlson3500.txt": "isam",
                gtsam_data / "w10000.graph": "toro", gtsam_data / "w20000.txt": "isam",
                gtsam_data / "w100.graph": "toro"}
    for path, dialect in expected.items():
        g = io.load(path)
        assert g.meta["toro_dialect"] == dialect, path
        other = "isam" if dialect == "toro" else "toro"
        with pytest.raises(FormatError, match="positive definite"):
            io.load(path, toro_dialect=other)


def test_cubicle_needs_block_diagonal(data_dir):
    with pytest.raises(FormatError, match=r"cubicle.g2o:5753: .*not positive definite"):
        io.load(data_dir / "cubicle.g2o")
    g = io.load(data_dir / "cubicle.g2o", indefinite="block-diagonal")
    assert g.meta["information_repaired"]["count"] == 5021
