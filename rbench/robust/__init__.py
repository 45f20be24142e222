"""Robust estimation, defined once: kernels, the threshold mapping onto each library's units,
method specs, and rbench's outer loops (GNC, adaptive Barron), PCM, switchable constraints."""
