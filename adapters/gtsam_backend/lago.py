"""``--init lago``: GTSAM's 2D LAGO (Carlone, Aragues, Castellanos, Bona, "A fast and
accurate approximation for planar pose graph optimization", IJRR 2014) through
``gtsam.lago.initialize``, as a library reference among rbench's initial guesses.

The GTSAM adapter offers it to core as a plugin strategy (``GtsamAdapter.initial_guesses``,
:func:`rbench.plugins.initial_guesses`), so rbench's core never imports GTSAM.  3D graphs
are a ConfigError ("lago is 2D; use chordal"), and so is information with cross terms
(GTSAM's LAGO assumes diagonal noise models: INTEL-sesync).
"""
from __future__ import annotations

import gtsam
import numpy as np

from rbench.init.chordal import check_connected
from rbench.errors import ConfigError
from rbench.graph.model import EdgeKind, PoseGraph
from rbench.robust.pcm import drop_rejected

from .graph import build, poses_from_values


def lago(graph: PoseGraph, use: np.ndarray) -> np.ndarray:
    """GTSAM's LAGO on the edges ``use``, through the adapter's graph builder: without
    prior edges its prior gauge holds pose 0 at its value and LAGO regularizes the angles
    along the odometric path (``useOdometricPath=True``, GTSAM's default, which keeps loop
    closures -- outliers among them -- out of that tree); with prior edges those anchor
    the graph, and LAGO uses its spanning tree (GTSAM 4.3.0's odometric path fails on
    them: ``map::at``)."""
    if graph.dim != 2:
        raise ConfigError("init lago is 2D; use chordal")
    check_connected(graph, use, "lago")
    sub = drop_rejected(graph, use)
    off = sub.information * (1.0 - np.eye(3))
    if np.any(off != 0):
        raise ConfigError(f"init lago: {graph.name or 'the graph'} has information with "
                          "cross terms, and GTSAM's LAGO assumes diagonal noise models; "
                          "use chordal")
    odometric = not np.any(sub.kind == EdgeKind.PRIOR)
    fg, _, _ = build(sub)
    return poses_from_values(gtsam.lago.initialize(fg, odometric), 2, graph.n_poses)
