"""Many episodes, one row each: the sweep runner (pool | Ray), stress sweeps, open-loop rollouts, ``nomj eval``."""
