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


#: the operators nomj ships, one ``<family>.pt`` (and its ``.json`` sidecar) per family
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"


def shipped_checkpoint(family: str) -> Path:
    """The shipped checkpoint of ``family`` (an id or alias); a clear error naming those shipped."""
    from .problems import resolve

    fid = resolve(family)
    path = CHECKPOINT_DIR / f"{fid}.pt"
    if not path.is_file():
        available = sorted(p.stem for p in CHECKPOINT_DIR.glob("*.pt"))
        raise ValueError(f"checkpoint: no shipped checkpoint for {fid}; shipped: {available}")
    return path
