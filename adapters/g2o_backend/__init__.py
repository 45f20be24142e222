"""g2o back-end of rbench (``--adapter g2o``), through the ``g2opy`` bindings.

:mod:`.adapter` holds :class:`~.adapter.G2oAdapter` and never imports ``g2opy`` at module
level (loading the entry point must not import the library); :mod:`.graph` builds and runs
the ``SparseOptimizer`` and is the only module that imports ``g2opy``.
"""
