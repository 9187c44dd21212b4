"""Evaluation: metrics, benchmark suites, sweeps and reports (shipped as ``nomj.eval``)."""
