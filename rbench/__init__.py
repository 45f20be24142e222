"""rbench: like-for-like benchmarks of robust pose-graph back-ends.

Core modules (no GTSAM/g2o/plotting imports here): :mod:`rbench.lie` (SE(2)/SE(3)),
:mod:`rbench.model` (the pose graph), :mod:`rbench.io` (g2o / TORO / iSAM files),
:mod:`rbench.registry` (named datasets), :mod:`rbench.generators` (synthetic graphs),
:mod:`rbench.outliers` (outlier injection).
"""
__version__ = "0.1.0"
