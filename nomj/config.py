"""Config dataclass helpers shared by every nomj config."""

from __future__ import annotations

from dataclasses import field


def documented(default, help_text: str):
    """A dataclass field with its documentation, which ``nomj ... --help`` and
    ``nomj families --config`` print (the dataclass is the CLI)."""
    return field(default=default, metadata={"help": help_text})
