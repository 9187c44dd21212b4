"""Frozen suites, the leaderboard, reports, and the compute-cost calibration the board's modes use."""
