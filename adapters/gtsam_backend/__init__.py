"""GTSAM back-end of rbench (``--adapter gtsam``): exact problem construction (:mod:`.graph`)
and solvers (:mod:`.solve`).  ``gtsam`` is imported only inside this package's modules, and
not by the package itself: loading the entry point (:mod:`.adapter`) must not import the
library (rbench.plugins), so a run on another back-end never pays GTSAM's 0.2-0.4 s import.
rbench's core never imports it."""
