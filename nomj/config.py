"""Config dataclass helpers shared by every nomj config."""

from __future__ import annotations

import datetime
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


def stamped_dir(out, group: str, name: str = "") -> Path:
    """A command's output folder: ``out`` where given, else ``runs/GROUP/NAME-<time>`` (``runs/GROUP/<time>``
    without a name), the time as ``%Y%m%d-%H%M%S``."""
    if out:
        return Path(out)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / group / (f"{name}-{stamp}" if name else stamp)
