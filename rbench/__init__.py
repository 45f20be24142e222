"""rbench: like-for-like benchmarks of robust pose-graph back-ends.

Core modules (no GTSAM/g2o/plotting imports here): :mod:`rbench.numerics.lie` (SE(2)/SE(3)),
:mod:`rbench.graph.model` (the pose graph), :mod:`rbench.graph.io` (g2o / TORO / iSAM files),
:mod:`rbench.graph.registry` (named datasets), :mod:`rbench.graph.generators` (synthetic graphs),
:mod:`rbench.graph.outliers` (outlier injection).
"""
__version__ = "0.1.0"
