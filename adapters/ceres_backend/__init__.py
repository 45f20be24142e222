"""Ceres Solver back-end: a C++ helper (``cpp/``, built by ``make ceres``) run as a subprocess."""
