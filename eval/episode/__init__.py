"""What an episode is and how one runs: the spec, its time limit and score, the stress axes, the runner."""
