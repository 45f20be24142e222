"""Hints: what a run's numbers suggest the user do next, in one line each (``rbench run``
prints them; README "Which method to start with" states the threshold).

A hint is advice, never a verdict: it names the measured reason and the remedy the project
measured best for it.
"""
from __future__ import annotations

#: a start that puts more than this share of the true loop closures outside the χ²(0.99)
#: gate misleads every method that judges residuals at the start (GNC's first control
#: parameter, a gated μ₀, DCS); M3500's odometry start puts 58 % there
START_GATE_SHARE = 0.25
#: GNC-family methods and kernels judge the start; the preset and a robust init do not need
#: the hint
_START_SENSITIVE = ("gnc", "irls")


def start_hint(rec) -> str | None:
    """Advice when ``rec``'s start put many true loop closures outside the gate
    (:data:`START_GATE_SHARE`; only with labels, which say which loop closures are true),
    unless the run already started from a robust initial guess or is the robust-start
    preset."""
    share = rec.init_true_loops_over_gate
    if share is None or share <= START_GATE_SHARE or rec.init != "file" \
            or (rec.spec or {}).get("preset"):
        return None
    method = (rec.spec or {}).get("method") or {}
    if method.get("strategy") not in _START_SENSITIVE or method.get("kernel") == "l2":
        return None
    return (f"hint: the start puts {share:.0%} of the true loop closures outside the "
            f"chi2(0.99) gate, so {rec.method} first judges them as outliers; try "
            f"--method robust-start (or --init robust-chordal), README 'Which method to "
            f"start with'")
