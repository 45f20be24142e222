"""Initial guesses: the strategies a run can start from (odometry, chordal, ...)."""
