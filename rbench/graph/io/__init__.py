"""Pose-graph file formats: g2o and TORO/iSAM readers and writers, ground-truth tables.

``load(path)`` reads any supported file (format told by its tags), ``write(graph, path)``
writes g2o or TORO (told by the extension).  See :mod:`rbench.graph.io.reader` for the tag table,
the TORO dialect rule and the information conventions.
"""
from rbench.graph.io.reader import ReadOptions, load, loads
from rbench.graph.io.writer import dumps, format_for_path, write

__all__ = ["ReadOptions", "load", "loads", "write", "dumps", "format_for_path"]
