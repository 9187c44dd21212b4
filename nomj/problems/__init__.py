"""The paper's analytic control problems: dynamics, environment functions, costs, samplers.

One module per family, its config beside its problem: :mod:`.bumps`, :mod:`.maze` (with the
maze generator), :mod:`.unicycle`, :mod:`.delivery`, :mod:`.lqr` (with the corrected closed
form); the shared base class, the environment-batch layout and the helpers in :mod:`.base`;
the versioned families in :mod:`.registry`.
"""

from .base import Problem, config_help
from .bumps import BumpsConfig, BumpsProblem
from .delivery import DELIVERY_WALLS, ROOM_WALLS, SENSING_RADIUS, T_MIN, DeliveryConfig, DeliveryProblem
from .dynamics import UNICYCLE, Dynamics, single_integrator, single_integrator_dynamics, unicycle
from .lqr import LQRConfig, LQRProblem
from .maze import Maze, MazeConfig, MazeProblem, generate_maze, grid_to_walls, walls_to_grid
from .registry import ALIASES, FAMILIES, FamilySpec, make, make_from_config, resolve
from .tasks import (
    Bump,
    BumpsTask,
    DeliveryTask,
    LQRTask,
    MazeTask,
    Task,
    UnicycleTask,
    Wall,
    task_from_dict,
    task_from_json,
)
from .unicycle import UnicycleConfig, UnicycleProblem

__all__ = [name for name in dir() if not name.startswith("_")]
