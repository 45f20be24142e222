"""read -> write -> read is exact, for the public datasets and for labelled outliers."""
import numpy as np
import pytest

from rbench.graph import io, registry
from rbench.graph.outliers import OutlierSpec, inject

FIELDS = ("ids", "poses", "edge_i", "edge_j", "measurements", "information", "kind",
          "is_outlier", "fixed")


def assert_identical(a, b, fields=FIELDS):
    for f in fields:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and np.array_equal(x, y), f


@pytest.mark.parametrize("name", ["INTEL-sesync", "M3500", "CSAIL", "FR079-toro", "city10000-isam",
                                  "sphere2500", "sphere2500-g2o", "parking-garage", "w10000",
                                  "sphere_bignoise", "smallGrid3D"])
def test_g2o_round_trip_is_bit_exact(data_dir, tmp_path, name):
    g = registry.load_dataset(name)
    path = tmp_path / "out.g2o"
    io.write(g, path)
    h = io.load(path)
    assert_identical(g, h)
    io.write(h, tmp_path / "again.g2o")
    assert path.read_bytes() == (tmp_path / "again.g2o").read_bytes()


@pytest.mark.parametrize("name", ["FR079-toro", "M3500", "w100"])
def test_toro_2d_round_trip_is_bit_exact(data_dir, tmp_path, name):
    g = registry.load_dataset(name)
    io.write(g, tmp_path / "out.graph")
    h = io.load(tmp_path / "out.graph")
    assert h.meta["toro_dialect"] == "toro"
    assert_identical(g, h, [f for f in FIELDS if f != "fixed"])


@pytest.mark.parametrize("name", ["sphere_bignoise", "sphere2500-g2o"])
def test_toro_3d_round_trip_is_exact_to_rounding(data_dir, tmp_path, name):
    g = registry.load_dataset(name)
    io.write(g, tmp_path / "out.graph")
    h = io.load(tmp_path / "out.graph")
    assert h.meta["toro_dialect"] == "toro"       # has VERTEX3 lines
    from rbench.numerics import lie
    for a, b in ((g.poses, h.poses), (g.measurements, h.measurements)):
        np.testing.assert_allclose(lie.to_matrix(3, a), lie.to_matrix(3, b), atol=1e-12)
    np.testing.assert_allclose(h.information, g.information, rtol=1e-12, atol=1e-9)


def test_outlier_labels_survive_the_file(data_dir, tmp_path):
    g = registry.load_dataset("INTEL-carlone")
    c = inject(g, OutlierSpec(ratio=0.4, seed=5, model="group"))
    for fmt in ("g2o", "toro"):
        path = tmp_path / f"c.{ 'g2o' if fmt == 'g2o' else 'graph'}"
        io.write(c, path)
        h = io.load(path)
        assert h.n_outliers == c.n_outliers > 0
        assert np.array_equal(h.is_outlier, c.is_outlier)
        assert np.array_equal(h.kind, c.kind)


def test_fix_lines_round_trip(tmp_path):
    text = ("VERTEX_SE2 3 0 0 0\nVERTEX_SE2 4 1 0 0\nVERTEX_SE2 7 2 0 0\n"
            "EDGE_SE2 3 4 1 0 0 1 0 0 1 0 1\nEDGE_SE2 4 7 1 0 0 1 0 0 1 0 1\nFIX 3\n")
    g = io.loads(text)
    assert g.fixed.tolist() == [0] and g.kind.tolist() == [0, 1]
    h = io.loads(io.dumps(g))
    assert_identical(g, h)


def test_edge_only_file_chains_odometry():
    text = ("EDGE_SE2 0 1 1 0 1.5707963267948966 1 0 0 1 0 1\n"
            "EDGE_SE2 1 2 1 0 1.5707963267948966 1 0 0 1 0 1\n"
            "EDGE_SE2 2 3 1 0 1.5707963267948966 1 0 0 1 0 1\n"
            "EDGE_SE2 0 3 0 1 -1.5707963267948966 1 0 0 1 0 1\n")
    g = io.loads(text)
    assert g.meta["initial_guess"] == "chained"
    np.testing.assert_allclose(g.poses[:, :2], [[0, 0], [1, 0], [1, 1], [0, 1]], atol=1e-12)
    np.testing.assert_allclose(g.mahalanobis_sq(), 0, atol=1e-20)
