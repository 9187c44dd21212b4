"""What an episode is: :class:`EpisodeSpec` (family, controller, sensing, physics, seed...) and
the facts every part derives from it — the planner family, the planner's view of a task, the
seeded task itself. The single scenario spec of ``nomj episode``, the sweeps and the Gym env.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nomj.compute import COMPUTE_MODES
from nomj.config import documented
from nomj.fields import check_ranges
from nomj.problems.delivery import SENSING_RADIUS
from nomj.problems.registry import SENSORS
from nomj.problems.tasks import DISC_FACTOR
from nomj.sim.crowd import CrowdParams
from nomj.sim.physics import Disturbances, PhysicsParams

#: harness self-tests (``EpisodeSpec.fault_injection``): what goes wrong on purpose
FAULTS = ("", "nan-plan", "solver-failure", "kill-worker")
#: The task family of ``nomj episode`` and ``nomj eval delivery`` when none is given.
DEFAULT_FAMILY = "delivery-onpath-v2"
#: The seed of ``nomj episode`` with no arguments: chosen (on the shipped operator) as a seed in
#: which a pedestrian on the way becomes visible within range and the robot replans around it
#: (re-chosen among seeds 0-15 when the shipped operator was fine-tuned; kept for
#: delivery-onpath-v2, where it still has both); ``tests/test_room.py`` checks that it has a
#: detection and a replan.
MAIN_SEED = 7
#: maze planners see the walls grown by this much (paper units; 0 = the true walls: growing them
#: by the robot radius, 0.018, or 0.03 changed nothing on 16 selection mazes, seeds 8000-8015)
MAZE_WALL_MARGIN = 0.0


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything that defines an episode run; written as ``config.json`` beside the results."""

    family: str = documented(
        DEFAULT_FAMILY,
        "task family: delivery-onpath-v2 (the room, pedestrians on the way), "
        "delivery-v3 (the room, the paper's pedestrian placement), their earlier versions "
        "delivery-onpath-v1 / delivery-v2 (w3 = 200, planner delivery-robot-v3), delivery-v1 (no room) or "
        "unicycle-v1",
    )
    controller: str = documented(
        "no-mpc",
        "open-loop, no-mpc, no-mpc+nlp (NO-MPC with an NLP safety layer), nlp-mpc, the baselines route-pursuit, "
        "dwa, mppi, a name an installed package registers, or module:attr (a class or factory; parameters as "
        "module:attr(key=value, ...))",
    )
    seed: int = documented(MAIN_SEED, "seed of the task (and of sensor/physics noise)")
    planner: str = documented("", "open-loop only: 'operator' (default) or 'ipopt'")
    checkpoint: str = documented("", "operator checkpoint (default: the shipped one of the planner family)")
    sensing: str = documented(
        "radius", "radius (paper, ‖c − x‖∞ ≤ R), lidar (rangefinder ring) or full (no sensing limit)"
    )
    sensing_radius: float = documented(SENSING_RADIUS, "R, paper units (1.5 m); lidar range too")
    lidar_rays: int = documented(72, "lidar: number of rangefinders in the ring")
    lidar_noise: float = documented(0.0, "lidar: std of range noise, m")
    lidar_dropout: float = documented(0.0, "lidar: probability that a ray's return is dropped")
    replan_every: float = documented(0.04, "MPC: paper time between replans (the paper's Δt = 0.04 = 0.8 s)")
    replan_on_detection: bool = documented(True, "MPC: also replan when the visible pedestrians change")
    terminal_radius: float = documented(
        0.0,
        "MPC: a terminal controller drives straight at the target within this "
        "distance (paper units; 0 = off, the planner runs to the end)",
    )
    keep_better: bool = documented(
        True,
        "MPC: follow the lower-cost of the new plan and the previous plan's tail "
        "(J under the current view; NLP-MPC re-solves from cold starts first)",
    )
    side_candidates: bool = documented(
        True,
        "NO-MPC: with pedestrians visible, also plan for views with a ghost pedestrian beside each one "
        "(one batched forward pass) and follow the cheapest plan under the true view; "
        "--no-side-candidates = the paper's single forward pass",
    )
    companions: bool = documented(
        True,
        "NO-MPC with side candidates: also take the candidates of the planner family's companion "
        "operators (its entry's ``companions``; delivery-robot-v4: delivery-robot-v3's, trained at w3 = 200), "
        "scored by the same J; --no-companions = the planner family's operator alone",
    )
    pedestrian_memory: float = documented(
        -1.0,
        "MPC: seconds a sensed pedestrian stays in the planner's view after it was last sensed, at the "
        "position last sensed (forgotten sooner when the robot is near it and senses nothing there); "
        "0 = only the pedestrians sensed now (the paper's B_k); -1 = the controller's default: "
        "NLP-MPC remembers for ever (a map of what it has seen), NO-MPC does not (both chosen on "
        "selection seeds 4000-4299)",
    )
    pedestrian_speed: float = documented(
        0.0, "moving pedestrians: velocity ~ U([-s, s]^2), paper units (0 = static, as the paper)"
    )
    max_time: float = documented(
        0.0,
        "episode time limit, s (0 = as nomj eval: max(95 s, 1.5 T* + 20 s) with T* "
        "the full-information NLP's optimal time; fixed-time tasks 1.5 x the horizon + 20 s)",
    )
    control_dt: float = documented(0.05, "tracking control period, s")
    compute: str = documented(
        "free",
        "free (the world waits while the controller computes: the paper's setting), measured (a command "
        "takes effect after the controller's own wall time x compute_scale of simulated time; meanwhile the "
        "robot keeps its previous command, braking at the start; machine- and load-dependent) or modelled "
        "(the same with each call's cost from the calibrated model of its counted work: deterministic, "
        "nomj.compute)",
    )
    compute_scale: float = documented(
        1.0,
        "measured / modelled compute: the cost x this (10: an embedded ARM board against one core here, "
        "docs/metrics.md says whence)",
    )
    compute_calibration: str = documented(
        "", "modelled compute: the calibration file (nomj compute calibrate; default: the one nomj ships)"
    )
    goal_tolerance: float = documented(
        0.03, "δ: success within this distance of the target position, paper units (0.3 m)"
    )
    call_limit: float = documented(
        30.0,
        "the most wall-clock seconds one controller call (reset or act) may take; a call past it is stopped "
        "and the episode ends as a fault (600x the control period: NLP-MPC's slowest crowd replans take seconds)",
    )
    video: bool = documented(True, "render video.mp4")
    fps: int = documented(20, "video frame rate")
    speed: float = documented(4.0, "video: simulated seconds per video second")
    width: int = documented(640, "video width")
    height: int = documented(480, "video height")
    camera: str = documented("top", "video camera: top or chase")
    physics: PhysicsParams = field(default_factory=PhysicsParams, metadata={"help": "the MuJoCo model's mismatch"})
    disturbances: Disturbances = field(
        default_factory=Disturbances, metadata={"help": "the loop's mismatch: delays, noise, dropout, pushes, patches"}
    )
    crowd: CrowdParams = field(
        default_factory=CrowdParams,
        metadata={"help": "people who walk: a crowd model moves the pedestrians (nomj.sim.crowd)"},
    )
    fault_injection: str = documented(
        "",
        "harness self-test only: nan-plan (the planner returns NaN controls), "
        "solver-failure (the planner raises) or kill-worker (the sweep worker dies)",
    )

    def __post_init__(self):  # specs read back from JSON carry dicts; every spec is checked at birth
        for name, cls in (("physics", PhysicsParams), ("disturbances", Disturbances), ("crowd", CrowdParams)):
            v = getattr(self, name)
            if isinstance(v, dict):
                known = {f.name for f in dataclasses.fields(cls)}
                unknown = sorted(set(v) - known)
                if unknown:
                    raise ValueError(
                        f"{name}: unknown field(s) {', '.join(unknown)}; valid: {', '.join(sorted(known))}"
                    )
                object.__setattr__(self, name, cls(**v))
        self.validate()

    @classmethod
    def from_dict(cls, d: dict) -> EpisodeSpec:
        """The spec of ``dataclasses.asdict(spec)`` (a ``config.json``'s ``episode``), every name checked."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"episode spec: unknown field(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}")
        return cls(**d)

    #: (low, high) of every number a user can set; ``None``: unbounded on that side (finite always);
    #: :meth:`validate` checks them with :func:`nomj.fields.check_ranges`, the CLI's flags with
    #: :func:`nomj.fields.ranged`
    RANGES = {
        "seed": (0, 2**63 - 1),
        "sensing_radius": (1e-6, 1.5),
        "lidar_rays": (1, 1440),
        "lidar_noise": (0.0, 1.0),
        "lidar_dropout": (0.0, 0.999),
        "replan_every": (1e-3, 2.5),
        "terminal_radius": (0.0, 1.5),
        "pedestrian_speed": (0.0, 5.0),
        "max_time": (0.0, 3600.0),
        "control_dt": (0.005, 1.0),
        "compute_scale": (0.01, 1000.0),
        "goal_tolerance": (1e-6, 0.5),
        "call_limit": (0.01, 3600.0),
        "fps": (1, 120),
        "speed": (0.05, 100.0),
        "width": (16, 4096),
        "height": (16, 4096),
    }

    def validate(self):
        """Check every field (type, finiteness, range, names); the message names the field."""
        numbers = [f.name for f in dataclasses.fields(self) if type(f.default) in (int, float)]
        check_ranges(self, {name: self.RANGES.get(name, (None, None)) for name in numbers})  # type, finite, range
        for f in dataclasses.fields(self):
            v, d = getattr(self, f.name), f.default
            if isinstance(d, bool) and not isinstance(v, bool):
                raise ValueError(f"{f.name}: must be true or false, got {v!r}")
            if isinstance(d, str) and not isinstance(v, str):
                raise ValueError(f"{f.name}: must be a string, got {v!r}")
        if self.camera not in ("top", "chase"):
            raise ValueError(f"camera: must be 'top' or 'chase', got {self.camera!r}")
        if self.planner not in ("", "operator", "ipopt", "fatrop"):
            raise ValueError(f"planner: must be 'operator', 'ipopt' or 'fatrop', got {self.planner!r}")
        if self.planner and parse_controller(self.controller)[0] != "open-loop":
            raise ValueError(f"planner: only the open-loop controller takes a planner; {self.controller} has its own")
        if self.checkpoint and not Path(self.checkpoint).is_file():
            raise ValueError(f"checkpoint: no such file {self.checkpoint!r}")
        if self.sensing not in SENSORS:
            raise ValueError(f"sensing: must be one of {', '.join(SENSORS)}, got {self.sensing!r}")
        if self.compute not in COMPUTE_MODES:
            raise ValueError(f"compute: must be one of {', '.join(COMPUTE_MODES)}, got {self.compute!r}")
        if self.compute_calibration and not Path(self.compute_calibration).is_file():
            raise ValueError(f"compute_calibration: no such file {self.compute_calibration!r}")
        scenario = self._resolve()
        fid, fam, controller = scenario.family_id, scenario.family, scenario.controller
        if self.checkpoint:
            trained = _checkpoint_family(self.checkpoint)
            if trained != fam.planner:
                raise ValueError(
                    f"checkpoint: {self.checkpoint!r} was trained for {trained}; {fid} plans with {fam.planner}"
                )
        if fam.maze:
            from nomj.checkpoint_arrays import CHECKPOINT_DIR

            main = controller.builtin.planners[0] if controller.builtin else None
            if (
                controller.builtin is not None
                and (main or self.planner or "operator") == "operator"  # "none": plans on its own
                and not self.checkpoint
                and not (CHECKPOINT_DIR / f"{fid}.pt").is_file()
            ):
                raise ValueError(
                    f"family: no operator is shipped for {fid}; plan with --planner ipopt, give --checkpoint, "
                    f"or run the shipped maze operator's family, --family maze{fam.config.size}-v3"
                )
        if self.pedestrian_memory < 0 and self.pedestrian_memory != -1:
            raise ValueError(
                f"pedestrian_memory: must be >= 0 s or -1 (the controller's default), got {self.pedestrian_memory!r}"
            )
        if self.fault_injection not in FAULTS:
            raise ValueError(
                f"fault_injection: must be one of {', '.join(repr(f) for f in FAULTS)}, got {self.fault_injection!r}"
            )
        if not isinstance(self.physics, PhysicsParams) or not isinstance(self.disturbances, Disturbances):
            raise ValueError("physics/disturbances: must be PhysicsParams/Disturbances")
        if not isinstance(self.crowd, CrowdParams):
            raise ValueError("crowd: must be CrowdParams")
        if self.crowd.active:
            if "delivery" not in fam.kinds:
                raise ValueError(f"crowd_model: a crowd walks in the delivery rooms, not in {fid}")
            if self.pedestrian_speed:
                raise ValueError(
                    "pedestrian_speed: the crowd model moves the pedestrians; leave pedestrian_speed at 0 with "
                    f"crowd_model {self.crowd.crowd_model!r}"
                )
        steps = self.control_dt / self.physics.timestep
        if abs(steps - round(steps)) > 1e-6 * steps or round(steps) < 1:
            raise ValueError(
                f"control_dt: must be a whole number of physics timesteps ({self.physics.timestep:g} s), got "
                f"{self.control_dt:g} s ({steps:.3g} steps); e.g. {max(1, round(steps)) * self.physics.timestep:g} s"
            )
        self.__dict__["_scenario"] = scenario  # validated: what it resolved to (the spec stays frozen)

    def _resolve(self) -> Scenario:
        """The family and the controller of this spec, each resolved once and checked as a pair."""
        from nomj.controllers.registry import check
        from nomj.problems import FAMILIES, resolve
        from nomj.problems.registry import episode_families

        fid = resolve(self.family)
        fam = FAMILIES[fid]
        if not fam.planner:
            raise ValueError(f"family: episodes run for {', '.join(episode_families())}, not {fid!r}")
        controller = resolve_controller(self.controller)
        kinds = set(fam.kinds)
        if not kinds & set(controller.tasks) and fam.maze and "maze-free-start" in controller.tasks:
            raise ValueError(
                f"controller: {fid} runs open-loop (closed loop replans from the robot's position: the "
                f"free-start families maze5-v2/v3), not {self.controller}"
            )
        check(controller, kinds, fid)
        scenario = Scenario(self, fid, fam, controller)
        if self.compute == "modelled":  # the calibration models this controller, as it is now
            compute_model(self, controller)
        if self.sensing not in fam.sensing and not (fam.maze and self.sensing == "radius"):
            if fam.maze:  # radius: the default, which means nothing here
                raise ValueError(
                    f"sensing: mazes have no pedestrians to sense; sensing {self.sensing!r} does not apply"
                )
            raise ValueError(f"sensing: {fid} admits {', '.join(fam.sensing) or 'no sensing'}, not {self.sensing!r}")
        return scenario

    def __getstate__(self):  # the resolved scenario (a user's controller class, a task) is not the spec's state
        return {k: v for k, v in self.__dict__.items() if k != "_scenario"}

    def __setstate__(self, state):
        self.__dict__.update(state)


def _checkpoint_family(path: str) -> str:
    """The family a checkpoint was trained for (read once per file and modification time)."""
    p = Path(path)
    return _checkpoint_family_cached(str(p.resolve()), p.stat().st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _checkpoint_family_cached(path: str, mtime_ns: int) -> str:
    from nomj.training import load_checkpoint

    return load_checkpoint(path)[2]["family"]


def resolve_controller(ref: str):
    """The registry's :class:`~nomj.controllers.registry.Resolved` of a controller reference."""
    from nomj.controllers.registry import resolve

    return resolve(ref)


def parse_controller(ref: str):
    from nomj.controllers.registry import parse

    return parse(ref)


def task_kinds(family: str) -> set[str]:
    """The task kinds (:data:`nomj.problems.registry.TASK_KINDS`) of a family's tasks (its entry's ``kinds``)."""
    from nomj.problems import FAMILIES, resolve

    return set(FAMILIES[resolve(family)].kinds)


def compute_model(spec, resolved=None):
    """The calibrated cost model of ``spec``'s controller (``compute = "modelled"``), else None. A
    calibration of another version of the controller (its source changed) is an error."""
    if spec.compute != "modelled":
        return None
    from nomj.compute import load, model_for

    resolved = resolved or scenario_of(spec).controller
    path = spec.compute_calibration or None
    model = model_for(resolved.canonical, path)
    calibrated = load(path)["controllers"][resolved.canonical].get("identity")
    if calibrated is not None and calibrated != json.loads(json.dumps(resolved.identity())):
        raise ValueError(
            f"compute_calibration: its model of {resolved.canonical} was fitted on another version of it "
            f"({calibrated.get('version')} against {resolved.identity().get('version')}); recalibrate with "
            f"`nomj compute calibrate --controllers '{resolved.canonical}'`"
        )
    return model


#: the spec's fields that :func:`sample_task` reads: one task under every other setting (a sweep's
#: reference times are keyed by the task they sample, :meth:`Scenario.task_ident`)
SAMPLE_FIELDS = ("family", "seed", "pedestrian_speed", "crowd")


@dataclass(frozen=True, eq=False)
class Scenario:
    """A spec resolved once, where it enters (:meth:`EpisodeSpec.validate`, at its birth): the spec,
    its family's registry entry, its controller's, and (sampled when first read, once) its problem
    and task. The episode runner, the sweep worker and the Gym env read it (:func:`scenario_of`).

    Attributes:
        spec: the validated :class:`EpisodeSpec`.
        family_id: the family's versioned id.
        family: its :class:`nomj.problems.registry.FamilySpec`.
        controller: its :class:`nomj.controllers.registry.Resolved`.
    """

    spec: EpisodeSpec
    family_id: str
    family: object
    controller: object

    @property
    def maze(self) -> bool:
        return self.family.maze

    @property
    def planner_id(self) -> str:
        """The planner family: the family whose operator/NLP plans for the robot in these tasks."""
        return self.family.planner

    @property
    def planner(self):
        """The planner family's registry entry."""
        from nomj.problems import FAMILIES

        return FAMILIES[self.planner_id]

    @property
    def sensing(self) -> str:
        """What the controller senses: ``"none"`` in a family with nothing to sense."""
        return self.spec.sensing if self.family.sensing else "none"

    @property
    def own(self) -> bool:
        """Whether the controller is one of nomj's own (a registry entry)."""
        return self.controller.builtin is not None

    @property
    def planner_kinds(self) -> tuple[str | None, str | None]:
        """(the planner's kind, the safety layer's kind) of nomj's own controller; (None, None) for a
        user's controller (it brings its own)."""
        builtin = self.controller.builtin
        if builtin is None:
            return None, None
        main, fallback = builtin.planners
        return main or self.spec.planner or "operator", fallback

    @property
    def companion_families(self) -> tuple[str, ...]:
        """The families whose shipped operators add candidates to the controller's (its entry's
        ``companions``; the planner family's entry names them)."""
        builtin, spec = self.controller.builtin, self.spec
        if builtin is None or not builtin.companions or not (spec.side_candidates and spec.companions):
            return ()
        return self.planner.companions

    @property
    def guided(self) -> bool:
        """Whether the planners plan to a route's subgoals (:class:`RouteGuide`)."""
        return getattr(self.planner.config, "layout_target", "layout") == "local"

    @functools.cached_property
    def _sample(self):
        return sample_task(self.spec)

    @property
    def problem(self):
        """The family's problem (built with the task, once)."""
        return self._sample[0]

    @property
    def task(self):
        """The seeded task (:func:`sample_task`, once)."""
        return self._sample[1]

    def with_task(self, task) -> Scenario:
        """This scenario with its task given, not drawn again: the task the sweep's main process
        sampled once (for its T* key) and handed to the worker with the job."""
        from nomj.problems import make

        self.__dict__["_sample"] = (make(self.spec.family), task)
        return self

    def task_ident(self) -> tuple:
        """The values of :data:`SAMPLE_FIELDS`: specs with equal idents sample the same task."""
        return tuple(
            json.dumps(dataclasses.asdict(v), sort_keys=True) if dataclasses.is_dataclass(v) else v
            for v in (self.family_id if f == "family" else getattr(self.spec, f) for f in SAMPLE_FIELDS)
        )

    def reference_key(self, cache) -> str:
        """The reference-time cache's key of this scenario's task (:class:`nomj.eval.episode.limits.ReferenceCache`)."""
        return cache.key(self.task, self.spec.seed)


def scenario_of(spec: EpisodeSpec) -> Scenario:
    """The :class:`Scenario` of a spec (resolved when the spec was validated, at its birth)."""
    scenario = spec.__dict__.get("_scenario")
    if scenario is None:
        spec.validate()
        scenario = spec.__dict__["_scenario"]
    return scenario


def planning_view(spec: EpisodeSpec):
    """``task -> task`` the planners of ``spec`` see: :func:`nomj.sim.scene.robot_view` with the
    pedestrians of the planner family (its height, and its σ, the true σ grown by the margin).
    Mazes: the task itself (the maze operators are trained on the true walls; the corridors are
    5.5 robot diameters wide at 5x5)."""
    sc = scenario_of(spec)
    if sc.maze:
        from nomj.problems.tasks import replace_validated

        margin = MAZE_WALL_MARGIN
        return lambda task: (
            replace_validated(task, walls=tuple(w.grown(margin) for w in task.walls)) if margin else task
        )
    planner, truth = sc.planner.config, sc.family.config
    if not hasattr(planner, "bump_height"):  # unicycle-v1: the bumps are the problem's own obstacles
        return lambda task: task
    from nomj.sim.scene import robot_view

    return functools.partial(
        robot_view, pedestrian_height=planner.bump_height, pedestrian_margin=DISC_FACTOR * (planner.sigma - truth.sigma)
    )


class RouteGuide:
    """The planner's view of a building (a planner family with ``layout_target = "local"``): a route on
    the known map, its subgoals handed to the planner.

    The route is the walls-only shortest path from the robot to the target
    (:func:`nomj.problems.paths.shortest_path` among the known walls grown by :data:`CLEARANCE`);
    at each replan the planner's target is the point :data:`LOOKAHEAD` along it beyond the robot's
    projection, halved (to no less than :data:`LOOKAHEAD_MIN`) until the straight line to it
    clears every wall by the robot's radius, at rest, heading the way there - the targets its
    operator was trained on - and the true target once that is within the look-ahead. A robot more
    than :data:`REROUTE` off the route (a pedestrian dodged) gets a new one from where it is.
    Pedestrians stay the planner's business: the route ignores them. One guide per episode (it
    keeps the route); ``T*`` is solved without it, to the true target.

    Why nomj departs from one plan to the target: across several rooms an operator's single plan
    must thread every doorway at once, and the one trained so (``delivery-robot-office-v1``) did not
    learn it in 40 min of training (docs/results.md, "Generated floor plans"); the field's navigation
    stacks split the problem the same way (a global route, a local planner).
    """

    CLEARANCE = 0.058  # the planners' wall growth (0.048) plus 1 cm
    LOOKAHEAD, LOOKAHEAD_MIN, REROUTE = 0.3, 0.1, 0.1
    ROBOT_RADIUS = 0.018

    def __init__(self, view=None):
        self.view, self.route, self._for = view, None, None

    def _route(self, p, task) -> None:
        from nomj.problems.paths import shortest_path

        walls = [w.as_tuple() for w in task.walls]
        self.route = shortest_path(p, task.target[:2], walls, self.CLEARANCE, bounds=(-0.5, 1.5))
        self._grown = np.array(walls, dtype=float).reshape(-1, 4) + self.ROBOT_RADIUS * np.array([-1, 1, -1, 1])
        self._for = (tuple(task.target[:2]), len(walls))

    def __call__(self, task):
        import math

        from nomj.controllers.baselines import carrot
        from nomj.problems.paths import segments_hit_boxes
        from nomj.problems.tasks import replace_validated

        seen = self.view(task) if self.view else task
        p = np.asarray(task.x0[:2], dtype=float)
        if self.route is None or self._for != (tuple(task.target[:2]), len(task.walls)):
            self._route(p, task)
        point, off = carrot(self.route, p, self.LOOKAHEAD)
        if off > self.REROUTE:
            self._route(p, task)
            point, off = carrot(self.route, p, self.LOOKAHEAD)
        if np.hypot(*(point - np.asarray(task.target[:2]))) < 1e-9:
            return seen  # the target itself is within the look-ahead
        look = self.LOOKAHEAD
        while look > self.LOOKAHEAD_MIN and segments_hit_boxes(p[None], point[None], self._grown).any():
            look *= 0.5
            point, _ = carrot(self.route, p, look)
        heading = math.atan2(point[1] - p[1], point[0] - p[0])
        return replace_validated(seen, target=(float(point[0]), float(point[1]), heading, 0.0))


def sample_task(spec: EpisodeSpec):
    """The seeded task of an episode (pedestrian velocities drawn after the task, same seed; a crowd's
    pedestrians replace the family's)."""
    from nomj.problems import make

    problem = make(spec.family)
    rng = np.random.default_rng(spec.seed)
    task = problem.sample(rng)
    if spec.crowd.active:  # the crowd's own pedestrians, from a stream of their own (same start and target)
        from nomj.sim.crowd import sample_pedestrians
        from nomj.units import DEFAULT_UNITS

        c = problem.config
        bumps = sample_pedestrians(
            task, spec.crowd, np.random.default_rng([spec.seed, 23]), DEFAULT_UNITS, c.sigma, c.bump_height, DISC_FACTOR
        )
        return problem, dataclasses.replace(task, bumps=bumps)
    if spec.pedestrian_speed > 0 and getattr(task, "bumps", ()):
        bumps = tuple(
            dataclasses.replace(b, velocity=tuple(rng.uniform(-spec.pedestrian_speed, spec.pedestrian_speed, 2)))
            for b in task.bumps
        )
        task = dataclasses.replace(task, bumps=bumps)
    return problem, task
