"""Config dataclass helpers shared by every nomj config."""

from __future__ import annotations

import os
from dataclasses import field
from pathlib import Path


def documented(default, help_text: str):
    """A dataclass field with its documentation, which ``nomj ... --help`` and
    ``nomj families --config`` print (the dataclass is the CLI)."""
    return field(default=default, metadata={"help": help_text})


def cache_dir() -> Path:
    """nomj's cache folder: ``$NOMJ_CACHE``, default ``runs/cache`` (T*, trained operators, ONNX graphs)."""
    return Path(os.environ.get("NOMJ_CACHE", Path("runs") / "cache"))


def __getattr__(name: str):
    """``CHECKPOINT_DIR`` and ``shipped_checkpoint`` live in :mod:`nomj.checkpoint_arrays` (they need the
    family registry, whose modules import this one); the old names forward there until their last
    importers move (then this goes, with its entry in tests/test_structure.py's ``TRANSITIONAL``)."""
    if name in ("CHECKPOINT_DIR", "shipped_checkpoint"):
        from . import checkpoint_arrays

        return getattr(checkpoint_arrays, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
