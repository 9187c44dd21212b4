"""The paper's analytic control problems: dynamics, environment functions, costs, samplers."""

from .core import (DELIVERY_WALLS, ROOM_WALLS, BumpsConfig, BumpsProblem, DeliveryConfig, DeliveryProblem,
                   LQRConfig, LQRProblem, MazeConfig, MazeProblem, Problem, UnicycleConfig,
                   UnicycleProblem, config_help)
from .dynamics import UNICYCLE, Dynamics, single_integrator, single_integrator_dynamics, unicycle
from .maze import Maze, generate_maze, grid_to_walls, walls_to_grid
from .registry import ALIASES, FAMILIES, FamilySpec, make, make_from_config, resolve
from .tasks import (Bump, BumpsTask, DeliveryTask, LQRTask, MazeTask, Task, UnicycleTask, Wall,
                    task_from_dict, task_from_json)

__all__ = [name for name in dir() if not name.startswith("_")]
