"""The controller interface: ``reset(task)``, then ``act(observation) -> Action`` every control period."""

from __future__ import annotations

from typing import Protocol

from nomj.problems import Task
from nomj.sim.episode import Action, Observation


class Controller(Protocol):
    name: str

    def reset(self, task: Task) -> None:
        """Start an episode on ``task`` (paper units)."""

    def act(self, obs: Observation) -> Action:
        """Wheel speeds for this control period and the plan being followed."""


__all__ = ["Action", "Controller", "Observation"]
