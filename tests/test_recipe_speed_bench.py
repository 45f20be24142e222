"""``benchmarks/recipe_speed_bench.py``'s verdict: where GTSAM's DCS reaches X*, the recipe
meets issue 25's speed goal only by reaching X* too within 2x DCS's time (a fast wrong
answer is "misses X*"); elsewhere by being no slower than GTSAM's GNC.  (The runs
themselves are the benchmark's, not a test's.)"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
bench = __import__("recipe_speed_bench")


@pytest.mark.parametrize("ate,seconds,dcs_at_opt,want", [
    (0.001, 0.9, True, "met"),          # at X*, within 2x DCS's 0.5 s
    (0.001, 1.1, True, "slower"),       # at X*, over 2x
    (0.199, 0.1, True, "misses X*"),    # fast, but off X* where DCS is on it
    (None, 0.1, True, "misses X*"),     # failed run
    (0.9, 20.0, False, "met"),          # DCS off X*: no slower than GNC's 30 s
    (0.9, 40.0, False, "slower"),
])
def test_verdict(ate, seconds, dcs_at_opt, want):
    assert bench._verdict(ate, seconds, 0.5, 30.0, dcs_at_opt, 0.05) == want
