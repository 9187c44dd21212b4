"""The one registry of problem families.

A family id is versioned (``unicycle-v1``): a published id never changes behaviour; a change of
defaults gets a new version. Each entry is a factory, its default config and tags, and every fact
the episodes read of the family: its planner family (the robot's view it is planned in), the
companion operators of a planner family, its task kinds (what a controller declares it runs) and
the sensing it admits. Nothing registers itself on import; this dict is the whole list of nomj's
own families, and :func:`register` adds one (docs/families.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from .base import Problem
from .bumps import BumpsConfig, BumpsProblem
from .delivery import DELIVERY_WALLS, ROOM_WALLS, DeliveryConfig, DeliveryProblem
from .lqr import LQRConfig, LQRProblem
from .maze import MazeConfig, MazeProblem
from .navigation import NavConfig, NavigationProblem
from .tasks import DISC_FACTOR, Wall
from .unicycle import UnicycleConfig, UnicycleProblem

#: the task kinds a family's tasks are of and a controller declares it runs
TASK_KINDS = ("delivery", "maze", "maze-free-start", "unicycle")
#: the sensors of an episode (``EpisodeSpec.sensing``)
SENSORS = ("radius", "lidar", "full")


@dataclass(frozen=True)
class FamilySpec:
    """A registered family: how to build it, its default config, tags and a one-line summary, and
    what its episodes read of it.

    Attributes:
        planner: the family whose operator / NLP plans for the robot in this family's tasks (the
            robot's view of them); ``""``: no episodes run on it (a planner's or the paper's family).
        companions: of a planner family: the families whose shipped operators also propose NO-MPC's
            candidate plans (``EpisodeSpec.companions``; :class:`nomj.planners.OperatorEnsemble`).
        kinds: the task kinds of its tasks (:data:`TASK_KINDS`; a controller declares those it runs).
        sensing: the sensors its episodes admit; ``()``: nothing to sense (the mazes have no
            pedestrians; their episodes run with the default ``radius``, which means nothing there).
    """

    factory: Callable[[str, object], Problem]
    config: object
    tags: tuple[str, ...]
    summary: str
    planner: str = ""
    companions: tuple[str, ...] = ()
    kinds: tuple[str, ...] = ()
    sensing: tuple[str, ...] = SENSORS

    @property
    def maze(self) -> bool:
        """Whether its tasks are mazes (no pedestrians, single-integrator plans tracked by the robot)."""
        return "maze" in self.kinds


def _maze_kinds(config) -> tuple[str, ...]:
    """Closed loop replans from the robot's position: only the free-start mazes are ``maze-free-start``."""
    return ("maze", "maze-free-start") if config.start == "free" else ("maze",)


def _maze(config, tags, summary, fid) -> FamilySpec:
    return FamilySpec(MazeProblem, config, tags, summary, planner=fid, kinds=_maze_kinds(config), sensing=())


#: the episode facts of the delivery families run in MuJoCo: planned in the view of ``planner``
def _delivery(planner: str) -> dict:
    return dict(planner=planner, kinds=("delivery",))


#: Obstacle growth of the robot's planning view, paper units: the robot's footprint radius
#: (0.18 m) plus three transition widths of the wall sigmoid (3/λ = 0.03, i.e. 0.3 m) in nomj's
#: 10 m arena. The sigmoid barrier is only 0.5 on a wall's face and ~0.05 a width 1/λ outside,
#: so plans hug the grown walls and cut their corners: a smaller margin put NO-MPC on the walls
#: (docs/results.md, The robot's planning margin). ``nomj.sim.scene.planning_margin`` computes the
#: same number from the robot model (a test keeps the two equal).
ROBOT_PLANNING_MARGIN = 0.048
#: Growth of the pedestrians in the planning view (delivery-robot-v2): the robot radius plus
#: 0.62 m — people get a wider berth than walls, and they are seen late (‖c − x‖∞ ≤ R = 1.5 m);
#: the wall margin let plans pass too near a pedestrian's centre (docs/results.md, The pedestrians'
#: planning margin).
PEDESTRIAN_PLANNING_MARGIN = 0.08
#: Height of a pedestrian's bump in the planning view (delivery-robot-v2; the paper's h = 1):
#: unlike a wall's saturated sigmoid, a Gaussian pushes plans away everywhere, in proportion to h.
PEDESTRIAN_PLANNING_HEIGHT = 4.0
#: Barrier weight w2 of delivery-robot-v3 (the paper's 400; the pedestrians' height is scaled by
#: 400/w2 so that their cost w2·h is v2's). The sigmoid wall is a plateau: crossing a grown wall
#: costs only w2 times the time spent inside it (~35 at w2 = 400), and the NLP drove straight
#: through a wall rather than pass a pedestrian (docs/results.md, The room's wall weight).
WALL_PLANNING_WEIGHT = 2000.0
#: Growth of the pedestrians in delivery-robot-v3: the robot radius plus 0.22 m. v2's 0.62 m closed
#: the room's passages (a pedestrian between a wall's corner and the next wall, 1.4 m of free
#: floor for the 0.36 m robot, left no way in the planner's view, and the NLP stood still or drove
#: through a wall).
ROOM_PEDESTRIAN_MARGIN = 0.04
_GROWN_WALLS = tuple(
    (a - ROBOT_PLANNING_MARGIN, b + ROBOT_PLANNING_MARGIN, c - ROBOT_PLANNING_MARGIN, d + ROBOT_PLANNING_MARGIN)
    for a, b, c, d in DELIVERY_WALLS
)


def _grown(walls, margin):
    """Walls grown by ``margin`` (:meth:`Wall.grown`, the rule the planner's view uses), rounded for JSON."""
    return tuple(tuple(round(v, 6) for v in Wall(*w).grown(margin).as_tuple()) for w in walls)


#: Wall weight w_B of the closed, free-start mazes (maze*-v2), against the paper's unstated "large"
#: (nomj's v1: 100). At w_B = 100 a plan that crosses a 0.2-wide wall quickly pays about what a
#: detour costs in ∫|u|², and plans did cross walls (docs/results.md, The mazes' wall weight); a
#: robot's walls are hard.
MAZE_ROBOT_WALL_WEIGHT = 1000.0
#: Route points of the maze*-v3 operators: 8 per maze cell of the side (a 5x5 route of ~1.3 units
#: has a point every 0.03, a sixth of a cell)
MAZE_ROUTE_KNOTS = {5: 40, 7: 56, 9: 72}
#: Start and target boxes inside the room (the paper's corners, [0, 0.1]² and [0.9, 1]², lie in
#: or against its walls): the robot starts ≥ 0.62 m from a wall face and 0.12 m outside the
#: planner's grown walls; targets keep 0.3 m more from the grown walls, out of their barrier's tail,
#: where NLP-MPC stopped short of them (docs/results.md, The room's start and target boxes).
ROOM_START = ((0.08, 0.08), (0.16, 0.16))
ROOM_GOAL = ((0.82, 0.82), (0.9, 0.9))
_ROOM = dict(
    walls=ROOM_WALLS + DELIVERY_WALLS,
    start_low=ROOM_START[0],
    start_high=ROOM_START[1],
    goal_low=ROOM_GOAL[0],
    goal_high=ROOM_GOAL[1],
)

#: Terminal weight w3 of delivery-robot-v4 (the paper's 200). J's pedestrian term is a barrier
#: integrated over time, so beside a pedestrian every plan that lasts pays it, and at w3 = 200 a
#: plan with T at its floor that stays 2.9 m from the target (w3·0.29 = 58) was cheaper than
#: passing: multi-start IPOPT (16 starts) stood still at a stalled NO-MPC state, as the operator
#: did; at w3 = 1000 IPOPT passed on the open side (docs/results.md, The robot's terminal weight).
ROBOT_TERMINAL_WEIGHT = 1000.0

#: The layouts a floor-plan planner trains on: those of episode seeds [0, 4000), the suites' train
#: split (nomj.eval.board.suites: selection 4000-4299 and test 6000-6499 stay unseen)
OFFICE_TRAIN_LAYOUTS = (0, 4000)
#: the most pedestrians of a crowd (nomj.sim.crowd.CrowdParams.crowd_max)
CROWD_MAX_PEDESTRIANS = 12

#: delivery-onpath-v1's sampler (see the family's comment)
_ONPATH = DeliveryConfig(
    **_ROOM, min_bumps=1, pedestrian_placement="path", hidden_radius=0.2, target_clearance=0.1, wall_clearance=6.0
)

#: delivery-robot-v3's config (v4 derives from it)
_ROBOT_V3 = DeliveryConfig(
    walls=_grown(ROOM_WALLS + DELIVERY_WALLS, ROBOT_PLANNING_MARGIN),
    w2=WALL_PLANNING_WEIGHT,
    sigma=round(0.02 + ROOM_PEDESTRIAN_MARGIN / 1.5, 6),
    bump_height=PEDESTRIAN_PLANNING_HEIGHT * 400.0 / WALL_PLANNING_WEIGHT,
    bump_normalization="peak",
    wall_clearance=1.0,
    start_region="mixed",
    start_speed_high=1.5,
    start_clearance=0.0,
    near_start=0.5,
    start_low=ROOM_START[0],
    start_high=ROOM_START[1],
    goal_low=ROOM_GOAL[0],
    goal_high=ROOM_GOAL[1],
    free_low=0.04,
    free_high=0.96,
    horizon_max=5.0,
)

FAMILIES: dict[str, FamilySpec] = {
    "bumps2d-v1": FamilySpec(
        BumpsProblem,
        BumpsConfig(dim=2),
        ("paper:6.1.1", "single-integrator", "stationary"),
        "2D single integrator, 2 stationary Gaussian bumps",
    ),
    "bumps3d-v1": FamilySpec(
        BumpsProblem,
        BumpsConfig(dim=3, start="box"),
        ("paper:6.1.3", "single-integrator", "stationary"),
        "3D single integrator, 2 stationary Gaussian bumps",
    ),
    "moving-bumps2d-v1": FamilySpec(
        BumpsProblem,
        BumpsConfig(dim=2, moving=True, start="box"),
        ("paper:6.1.2", "single-integrator", "moving"),
        "2D single integrator, 2 bumps moving at constant velocity",
    ),
    "moving-bumps3d-v1": FamilySpec(
        BumpsProblem,
        BumpsConfig(dim=3, moving=True, start="box"),
        ("paper:6.1.3", "single-integrator", "moving"),
        "3D single integrator, 2 bumps moving at constant velocity",
    ),
    **{
        f"maze{n}-v1": _maze(
            MazeConfig(size=n),
            ("paper:6.2", "single-integrator", "walls"),
            f"2D single integrator through a random {n}x{n} maze",
            f"maze{n}-v1",
        )
        for n in (5, 7, 9)
    },
    # w_B: a robot's walls are hard (see MAZE_ROBOT_WALL_WEIGHT)
    **{
        f"maze{n}-v2": _maze(
            MazeConfig(size=n, start="free", w_B=MAZE_ROBOT_WALL_WEIGHT),
            ("nomj", "single-integrator", "walls"),
            f"{n}x{n} maze closed by walls, start anywhere in free space, goal room (0, 0); App. C's operator",
            f"maze{n}-v2",
        )
        for n in (5, 7, 9)
    },
    # the v2 mazes and cost; the operator also sees the fewest-cells route (MazeRouteOperator)
    **{
        f"maze{n}-v3": _maze(
            MazeConfig(size=n, start="free", w_B=MAZE_ROBOT_WALL_WEIGHT, route_knots=MAZE_ROUTE_KNOTS[n]),
            ("nomj", "single-integrator", "walls"),
            f"maze{n}-v2's mazes and cost; the operator bends the fewest-cells route through the maze"
            + (": the replanning family of MuJoCo maze episodes" if n == 5 else ""),
            f"maze{n}-v3",
        )
        for n in (5, 7, 9)
    },
    "unicycle-v1": FamilySpec(
        UnicycleProblem,
        UnicycleConfig(),
        ("paper:6.3", "unicycle", "stationary"),
        "unicycle to a sampled pose among 2 Gaussian bumps",
        planner="unicycle-v1",
        kinds=("unicycle",),
    ),
    "delivery-v1": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(),
        ("paper:6.4", "unicycle", "free-time", "walls"),
        "free-terminal-time unicycle delivery, 3 walls + up to 2 pedestrians",
        **_delivery("delivery-robot-v2"),
    ),
    # The delivery task as the MuJoCo robot's planner sees it: Appendix D's walls and
    # σ = 0.02 pedestrians grown by ROBOT_PLANNING_MARGIN (walls on every side; σ' = σ + margin/1.5,
    # so that the 1.5σ' disc is the pedestrian's 1.5σ disc grown by the margin), peak-1 bumps
    # (with the paper's density, peak ≈ 400 at σ = 0.02, training learned not to move), and starts
    # anywhere in free space, moving or not, headings U[-π, π] — the states MPC replans from.
    "delivery-robot-v1": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(
            walls=tuple(tuple(round(v, 6) for v in w) for w in _GROWN_WALLS),
            sigma=round(0.02 + ROBOT_PLANNING_MARGIN / DISC_FACTOR, 6),
            bump_normalization="peak",
            wall_clearance=1.0,
            start_region="free",
            start_speed_high=1.5,
            start_clearance=0.0,
        ),
        ("paper:6.4", "unicycle", "free-time", "walls", "robot-view"),
        "the robot planner's view of delivery-v1: obstacles grown by the robot radius, peak-1 bumps",
    ),
    # v2: starts half from v1's box, half anywhere in free space ('mixed': the box teaches the
    # route around the walls that MPC episodes take, the free half the states MPC replans from;
    # either alone failed in closed loop: docs/results.md, The robot planner's starts), and
    # pedestrians grown by PEDESTRIAN_PLANNING_MARGIN with height PEDESTRIAN_PLANNING_HEIGHT; half
    # of the pedestrians stand near the start (near_start), as visible pedestrians always do in MPC.
    "delivery-robot-v2": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(
            walls=tuple(tuple(round(v, 6) for v in w) for w in _GROWN_WALLS),
            sigma=round(0.02 + PEDESTRIAN_PLANNING_MARGIN / 1.5, 6),
            bump_height=PEDESTRIAN_PLANNING_HEIGHT,
            bump_normalization="peak",
            wall_clearance=1.0,
            start_region="mixed",
            start_speed_high=1.5,
            start_clearance=0.0,
            near_start=0.5,
        ),
        ("paper:6.4", "unicycle", "free-time", "walls", "robot-view"),
        "the robot planner's view of delivery-v1: walls grown by the robot radius, wider and taller "
        "peak-1 pedestrians, box + free starts",
    ),
    # The room: Appendix D's walls inside four boundary walls, start and target boxes
    # moved inside the room; the paper's pedestrian placement.
    "delivery-v2": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(**_ROOM),
        ("paper:6.4", "unicycle", "free-time", "walls", "room"),
        "delivery-v1 in a room with four boundary walls, the paper's pedestrian placement",
        **_delivery("delivery-robot-v3"),
    ),
    # Pedestrians on the way: 1-2 pedestrians on the walls-only shortest route from the
    # start to the target, hidden from the start (R = 0.15 < 0.2), clear of the target, so that the
    # robot meets them only when it is close and must change its plan; 1.2 m (6σ) from every wall,
    # so that a way around is left (0.9 m beside the pedestrian for the 0.36 m robot); 2 m left no
    # place on most paths through this room.
    "delivery-onpath-v1": FamilySpec(
        DeliveryProblem,
        _ONPATH,
        ("paper:6.4", "unicycle", "free-time", "walls", "room", "on-path"),
        "delivery in the room with 1-2 pedestrians on the way, unseen from the start",
        **_delivery("delivery-robot-v3"),
    ),
    # The room families planned in delivery-robot-v4's view: the same tasks seed for seed
    # as delivery-onpath-v1 / delivery-v2 (w3 does not enter the sampler), with the cost's w3 =
    # ROBOT_TERMINAL_WEIGHT; the reference time T* of the time limit and every figure change with
    # the planner, so they are new versions and the old ids keep their planner (delivery-robot-v3).
    "delivery-onpath-v2": FamilySpec(
        DeliveryProblem,
        dataclasses.replace(_ONPATH, w3=ROBOT_TERMINAL_WEIGHT),
        ("paper:6.4", "unicycle", "free-time", "walls", "room", "on-path"),
        "delivery-onpath-v1's tasks with w3 = 1000, planned in delivery-robot-v4's view",
        **_delivery("delivery-robot-v4"),
    ),
    "delivery-v3": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(**_ROOM, w3=ROBOT_TERMINAL_WEIGHT),
        ("paper:6.4", "unicycle", "free-time", "walls", "room"),
        "delivery-v2's tasks with w3 = 1000, planned in delivery-robot-v4's view",
        **_delivery("delivery-robot-v4"),
    ),
    # The robot planner's view of the room families: v2's planning view (grown walls,
    # wider and taller peak-1 pedestrians, mixed starts, near-start pedestrians) with the room's
    # walls grown like the others, starts inside the room, walls 5x costlier to cross
    # (WALL_PLANNING_WEIGHT) and T at most 5 (horizon_max).
    "delivery-robot-v3": FamilySpec(
        DeliveryProblem,
        _ROBOT_V3,
        ("paper:6.4", "unicycle", "free-time", "walls", "room", "robot-view"),
        "the robot planner's view of the room families: all walls grown by the robot radius, wider and "
        "taller peak-1 pedestrians, box + free starts in the room",
    ),
    # v4: v3 with the terminal weight w3 = 1000 (ROBOT_TERMINAL_WEIGHT) and v3's last
    # training sampler (at least one pedestrian, 70 % of them ahead of the start, met head-on).
    # Its companion: v4's operator passes the pedestrians that stalled v3's but runs into more of
    # them; both operators' candidates, chosen by clearance and then J under v4's cost, do better than
    # either alone (docs/results.md, The robot planner's companion operator).
    "delivery-robot-v4": FamilySpec(
        DeliveryProblem,
        dataclasses.replace(
            _ROBOT_V3, w3=ROBOT_TERMINAL_WEIGHT, near_start=0.7, near_start_placement="ahead", min_bumps=1
        ),
        ("paper:6.4", "unicycle", "free-time", "walls", "room", "robot-view"),
        "delivery-robot-v3 with a 5x terminal weight (w3 = 1000): a plan that stands still beside a "
        "pedestrian no longer beats one that passes it",
        companions=("delivery-robot-v3",),
    ),
    # People who walk: the room of delivery-v3 (start and target boxes, w3 = 1000) whose
    # pedestrians a crowd model places and walks (EpisodeSpec.crowd; without one: 0-12 standing in
    # the paper's box), planned in delivery-robot-crowd-v1's view.
    "delivery-crowd-v1": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(**_ROOM, w3=ROBOT_TERMINAL_WEIGHT, max_bumps=CROWD_MAX_PEDESTRIANS),
        ("unicycle", "free-time", "walls", "room", "crowd"),
        "the room with 0-12 pedestrians, walked by a crowd model, planned in delivery-robot-crowd-v1's view",
        **_delivery("delivery-robot-crowd-v1"),
    ),
    # Rooms nobody drew: a generated floor plan inside the room's boundary walls every
    # task (nomj.problems.floorplan), its pedestrians from a crowd model; planned in
    # delivery-robot-crowd-v1's view (walls are tokens of the operator).
    "delivery-office-v1": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(walls=ROOM_WALLS, w3=ROBOT_TERMINAL_WEIGHT, layout="floorplan", max_bumps=0),
        ("unicycle", "free-time", "walls", "room", "generated"),
        "a generated floor plan (rooms, corridor, doorways, furniture) in the room, pedestrians from a crowd model",
        **_delivery("delivery-robot-office-v2"),
    ),
    # The planner of the crowds: delivery-robot-v4's view with up to 12 pedestrians that
    # move (tokens with velocities, the paper's moving bumps), their predicted displacement
    # saturating at 3 s (prediction_horizon 0.15); trained on walkers up to 1.4 m/s, 30 % of them
    # ahead of the start.
    "delivery-robot-crowd-v1": FamilySpec(
        DeliveryProblem,
        dataclasses.replace(
            _ROBOT_V3,
            w3=ROBOT_TERMINAL_WEIGHT,
            near_start=0.3,
            near_start_placement="ahead",
            min_bumps=1,
            max_bumps=CROWD_MAX_PEDESTRIANS,
            moving_pedestrians=True,
            prediction_horizon=0.15,
            pedestrian_speed_high=2.8,
        ),
        ("unicycle", "free-time", "walls", "room", "robot-view", "moving"),
        "delivery-robot-v4 with up to 12 moving pedestrians (tokens with velocities)",
    ),
    # The planner of generated floor plans: delivery-robot-crowd-v1's view with the layout's
    # walls as tokens, grown by the robot's planning margin as an episode's are (robot_view). Trained
    # on the layouts of office-v1's train split only (episode seeds 0-3999, OFFICE_TRAIN_LAYOUTS):
    # each task draws one of them and a new start (half on the floor anywhere, heading any, moving),
    # pedestrians and velocities; the selection (4000-4299) and test (6000-6499) layouts are unseen.
    "delivery-robot-office-v1": FamilySpec(
        DeliveryProblem,
        _OFFICE_V1 := dataclasses.replace(
            _ROBOT_V3,
            walls=_grown(ROOM_WALLS, ROBOT_PLANNING_MARGIN),
            w3=ROBOT_TERMINAL_WEIGHT,
            layout="floorplan",
            layout_margin=ROBOT_PLANNING_MARGIN,
            layout_seeds=OFFICE_TRAIN_LAYOUTS,
            near_start=0.3,
            near_start_placement="ahead",
            min_bumps=1,
            max_bumps=CROWD_MAX_PEDESTRIANS,
            center_low=0.04,
            center_high=0.96,
            moving_pedestrians=True,
            prediction_horizon=0.15,
            pedestrian_speed_high=2.8,
        ),
        ("unicycle", "free-time", "walls", "room", "robot-view", "moving", "generated"),
        "delivery-robot-crowd-v1 on generated floor plans (walls as tokens; trained on office-v1's train layouts)",
    ),
    # v2: the office planner as the local planner of a route on the known map (nomj.eval.episode.spec.RouteGuide):
    # v1's tasks with the target a point in straight sight 1-4 m from the start, at rest, heading the
    # way there (layout_target "local"), the subgoals the route hands the operator
    "delivery-robot-office-v2": FamilySpec(
        DeliveryProblem,
        DeliveryConfig(
            **{
                **{f.name: getattr(_OFFICE_V1, f.name) for f in dataclasses.fields(_OFFICE_V1)},
                "layout_target": "local",
            }
        ),
        ("unicycle", "free-time", "walls", "room", "robot-view", "moving", "generated"),
        "delivery-robot-office-v1 with local targets: the planner of a route's subgoals",
    ),
    # The navigation formulation (nomj.problems.navigation): the local problem a navigation MPC poses
    # at every replan - a fixed 3 s horizon in the robot's frame, progress along a global route, barriers
    # to the walls near the robot and to pedestrians predicted from their velocities, a speed reference.
    # A planner family: the navigation controllers (nav-nlp-mpc, nav-no-mpc) plan in it on every
    # delivery family; its sampler draws local instances from office-v1's train layouts, the room and
    # crowds.
    "nav-v1": FamilySpec(
        NavigationProblem,
        NavConfig(),
        ("unicycle", "receding-horizon", "walls", "moving", "generated", "navigation"),
        "receding-horizon navigation: route progress, contouring, wall and predicted-pedestrian barriers, "
        "speed reference (robot frame, SI)",
    ),
    **{
        f"lqr{dof}-v1": FamilySpec(
            LQRProblem,
            LQRConfig(dof=dof),
            ("paper:6.5", "lqr", "closed-form"),
            f"scalar LQR, abs terminal cost, varying {varying}",
        )
        for dof, varying in ((2, "(xi, x0)"), (3, "(r, xi, x0)"), (4, "(q, r, xi, x0)"))
    },
}

#: Short names a user may type; each resolves to the newest version of a family.
ALIASES = {fid.rsplit("-v", 1)[0]: fid for fid in sorted(FAMILIES)}


def register(fid: str, spec: FamilySpec) -> FamilySpec:
    """Add a family (one entry: everything nomj reads of a family is a field of its :class:`FamilySpec`).

    ``fid`` is versioned (``name-vN``) and new; ``spec.planner`` names ``fid`` itself or a registered
    family, ``spec.companions`` registered families, ``spec.kinds`` and ``spec.sensing`` known names.
    Its unversioned alias is added when no family has it yet (a registered version never takes the
    alias of nomj's own). Registration is per process: a sweep's worker processes see a family only
    if the code that registers it runs in them too (docs/families.md)."""
    name, _, version = fid.rpartition("-v")
    if not name or not version.isdigit():
        raise ValueError(f"family: an id is name-vN (versioned), got {fid!r}")
    if fid in FAMILIES:
        if FAMILIES[fid] == spec:
            return spec  # registering the same entry twice (a module imported again) changes nothing
        raise ValueError(f"family: {fid} is registered already (a published id never changes: give a new version)")
    if not isinstance(spec, FamilySpec):
        raise ValueError(f"family: {fid}'s entry must be a FamilySpec, got {type(spec).__name__}")
    for field_name, names in (("planner", (spec.planner,) if spec.planner else ()), ("companions", spec.companions)):
        unknown = [n for n in names if n != fid and n not in FAMILIES]
        if unknown:
            raise ValueError(f"{field_name}: {fid}'s {field_name} {', '.join(unknown)} is not a registered family")
    for field_name, names, valid in (("kinds", spec.kinds, TASK_KINDS), ("sensing", spec.sensing, SENSORS)):
        unknown = sorted(set(names) - set(valid))
        if unknown or isinstance(names, str):
            raise ValueError(f"{field_name}: {fid}'s {field_name} must be a tuple of {', '.join(valid)}, got {names!r}")
    if spec.planner and not spec.kinds:
        raise ValueError(
            f"kinds: {fid} runs episodes (planner {spec.planner}); say its task kinds ({', '.join(TASK_KINDS)})"
        )
    FAMILIES[fid] = spec
    ALIASES.setdefault(name, fid)
    return spec


def episode_families() -> list[str]:
    """The families episodes run on (those with a planner family), in the registry's order."""
    return [fid for fid, f in FAMILIES.items() if f.planner]


def resolve(family: str) -> str:
    """Full versioned id for ``family`` (an id or an unversioned alias such as ``unicycle``)."""
    if family in FAMILIES:
        return family
    if family in ALIASES:
        return ALIASES[family]
    raise ValueError(f"family: unknown family {family!r}; valid ids: {', '.join(sorted(FAMILIES))}")


def make(family: str, **overrides) -> Problem:
    """Build a problem from its id, overriding default config fields by keyword.

    Raises:
        ValueError: unknown family (the message lists the valid ids) or unknown config field.
    """
    fid = resolve(family)
    spec = FAMILIES[fid]
    names = {f.name for f in dataclasses.fields(spec.config)}
    bad = sorted(set(overrides) - names)
    if bad:
        raise ValueError(f"{bad[0]}: not a config field of {fid}; valid fields: {', '.join(sorted(names))}")
    config = dataclasses.replace(spec.config, **overrides)
    return spec.factory(fid, config)


def make_from_config(family: str, config: dict) -> Problem:
    """Rebuild a problem from a resolved config written as JSON (tuples arrive as lists)."""
    fid = resolve(family)
    defaults = FAMILIES[fid].config
    kwargs = {}
    for name, v in config.items():
        if isinstance(getattr(defaults, name, None), tuple):  # JSON turned tuples into lists
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kwargs[name] = v
    return make(fid, **kwargs)
