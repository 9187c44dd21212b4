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
