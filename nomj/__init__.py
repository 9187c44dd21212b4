"""nomj: a MuJoCo-backed benchmark for learned solution operators of optimal control."""

__version__ = "0.1.0"
