"""The one controller registry: nomj's own controllers and a user's, found the same way.

A controller reference (``EpisodeSpec.controller``) is one of

* a registered name: nomj's own (:data:`BUILTINS`) or one an installed package declares in the
  entry-point group ``nomj.controllers`` (``[project.entry-points."nomj.controllers"]
  my-ctl = "my_pkg.ctl:MyController"`` in its ``pyproject.toml``);
* ``module:attr`` — a class or factory in an importable module (the working directory is on the
  path, as for ``python -m``) or ``path/to/file.py:attr``.

Either may carry keyword parameters, ``name(key=value, ...)``, passed to the class or factory:
``examples.pursuit:PursuitController(speed=0.6, mode='fast')``. Values are Python literals read
strictly: numbers (finite), quoted strings, ``True``/``False``/``None``, and lists, tuples and dicts
of those; a key given twice, a bare word (``true``, ``nan``) or a number that is not finite
(``1e999``) is refused, naming the parameter.

A controller's **identity** — its canonical name, parameters and version — is part of every
sweep row's key (:func:`identity`): the ``version`` it declares (a class attribute or an attribute
of the factory), else a hash of the source file that defines it, so a changed controller never
resumes the rows of the old one. nomj's own controllers are hashed the same way.

Each entry says which task kinds it runs (``delivery``, ``maze``, ``maze-free-start``, ``unicycle``;
a user's controller may declare ``tasks``, default: all); :func:`check` refuses any other pair.
Everything nomj reads of one of its own controllers is a field of its :class:`Builtin` entry (its
builder, planners, pedestrian memory, task kinds); :func:`register` adds one (docs/controllers.md).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import importlib.util
import inspect
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from nomj.problems.registry import TASK_KINDS

ENTRY_POINT_GROUP = "nomj.controllers"


class ControllerError(ValueError):
    """A controller reference that cannot be resolved, built or run on a family (names the field)."""


@dataclass(frozen=True)
class Builtin:
    """One of nomj's own controllers.

    Attributes:
        name: the registered name.
        description: one line for ``--help`` and the docs.
        tasks: task kinds it runs.
        planners: (its planner's kind, its safety layer's kind); ``None`` = ``EpisodeSpec.planner``.
        module: the module whose source versions it (its identity's hash, with :data:`PLAN_MODULES`
            for those that plan with nomj's planners).
        build: its builder, ``(scenario, planners, units, view) -> controller``: a callable or a
            ``"module:function"`` imported when first built (a sweep's main process never imports
            the controllers). ``scenario`` is the episode's resolved scenario
            (:class:`nomj.eval.episode.spec.Scenario`: ``spec``, ``family``, ``maze``, ``planner_id``,
            ``controller``); ``planners`` its :class:`~nomj.eval.episode.runner.Planners` (None for
            one that plans on its own, ``planners[0] == "none"``); ``view`` the planner's view of a task.
        build_maze: its builder on the maze families; ``None``: ``build``.
        memory_s: its pedestrian memory, s, when ``EpisodeSpec.pedestrian_memory`` is -1.
        companions: whether it takes the candidates of the planner family's companion operators
            (``EpisodeSpec.companions``).
        follows_route: whether it replans to a route's subgoals in the families whose planner plans
            to local targets (:class:`nomj.eval.episode.spec.RouteGuide`).
        plan_modules: further modules that compute its plans (hashed into its identity with ``module``):
            the navigation controllers' problem, NLP and operator.
        checkpoints: the families whose shipped operator checkpoints it plans with on its own (``planners``
            ``"none"``): their weights' hashes are part of its rows' keys, as the planner operators' are
            (:func:`nomj.eval.sweeps.runner.operator_hashes`), so a retrained operator never resumes the
            rows of the old one.
    """

    name: str
    description: str
    tasks: tuple[str, ...]
    planners: tuple[str | None, str | None]
    module: str
    build: Callable | str = field(default=None, compare=False)
    build_maze: Callable | str | None = field(default=None, compare=False)
    memory_s: float = 0.0
    companions: bool = False
    follows_route: bool = True
    plan_modules: tuple[str, ...] = ()
    checkpoints: tuple[str, ...] = ()

    def builder(self, maze: bool) -> Callable:
        """Its builder for a maze family or another (a ``"module:function"`` imported here)."""
        b = (self.build_maze or self.build) if maze else self.build
        if isinstance(b, str):
            module_name, _, attr = b.partition(":")
            b = importlib.import_module(module_name)
            for part in attr.split("."):
                b = getattr(b, part)
        return b


# ---- the builders of nomj's own controllers -------------------------------------------------
#: the pedestrian memory (s) of each MPC controller when ``EpisodeSpec.pedestrian_memory`` is -1 is its
#: entry's ``memory_s``: NLP-MPC keeps a map of what it has seen (a pedestrian flickering at the edge
#: of sensing would cold-start its NLP at every change), NO-MPC forgets (its operator stalls near
#: remembered pedestrians); chosen on selection seeds (docs/results.md, "The MPC's pedestrian memory")
def mpc_options(scenario, units, view) -> dict:
    """The options of nomj's MPC controllers, from the scenario's spec and the controller's entry."""
    spec = scenario.spec
    memory = (
        spec.pedestrian_memory
        if spec.pedestrian_memory >= 0
        else 0.0
        if spec.crowd.active  # people who walk are not where they were seen: no map of them
        else scenario.controller.builtin.memory_s
    )
    return dict(
        pedestrian_memory=memory,
        sensing_radius=spec.sensing_radius,
        units=units,
        replan_every=spec.replan_every,
        replan_on_detection=spec.replan_on_detection,
        task_view=view,
        terminal_radius=spec.terminal_radius,
        keep_better=spec.keep_better,
    )


def _open_loop(scenario, p, units, view):
    from nomj.controllers.open_loop import OpenLoop

    return OpenLoop(p.main, units=units, task_view=view)


def _no_mpc(scenario, p, units, view):  # no-mpc+nlp: with the NLP as safety layer (p.fallback)
    from nomj.controllers.mpc import NOMPC

    return NOMPC(
        p.main, fallback=p.fallback, side_candidates=scenario.spec.side_candidates, **mpc_options(scenario, units, view)
    )


def _nlp_mpc(scenario, p, units, view):
    from nomj.controllers.mpc import NLPMPC

    return NLPMPC(p.main, **mpc_options(scenario, units, view))


def _maze_open_loop(scenario, p, units, view):
    from nomj.controllers.maze import MazeOpenLoop

    return MazeOpenLoop(p.main, units, view)


def _maze_replanner(scenario, p, units, view):  # no-mpc+nlp: with the NLP for plans that cross a wall
    from nomj.controllers.maze import MazeReplanner

    spec = scenario.spec
    return MazeReplanner(p.main, units, spec.replan_every, view, fallback=p.fallback, keep_better=spec.keep_better)


def _route_pursuit(scenario, p, units, view):
    from nomj.controllers.baselines import RoutePursuit

    return RoutePursuit()


def _dwa(scenario, p, units, view):
    from nomj.controllers.baselines import DWA

    return DWA()


def _orca(scenario, p, units, view):
    from nomj.controllers.reactive import ORCA

    return ORCA()


def _social_force(scenario, p, units, view):
    from nomj.controllers.reactive import SocialForce

    return SocialForce()


def _mppi(scenario, p, units, view):
    from nomj.controllers.baselines import MPPIPlanner
    from nomj.controllers.mpc import MPCController
    from nomj.problems import make

    spec, maze = scenario.spec, scenario.maze
    planner = MPPIPlanner(make(scenario.planner_id), seed=spec.seed, remember=maze)
    if maze:  # the maze replanner's loop (re-timed reference, route keeping) around MPPI's paths
        from nomj.controllers.maze import MazeReplanner

        return MazeReplanner(planner, units, spec.replan_every, view, keep_better=spec.keep_better)
    return MPCController(planner, warm_start=True, **mpc_options(scenario, units, view))


#: the modules that compute a navigation controller's plans besides its own: the local problem and its NLP
NAV_MODULES = ("nomj.problems.navigation", "nomj.solvers")
#: what the reactive rows (orca, social-force) run besides their own module: the walkers' tracks and the carrot
REACTIVE_MODULES = ("nomj.controllers.nav", "nomj.controllers.baselines")
#: the navigation family whose shipped operator ``nav-no-mpc`` plans with (nomj.controllers.nav.NAV_FAMILY)
NAV_FAMILY = "nav-v1"


def _nav_nlp_mpc(scenario, p, units, view):
    from nomj.controllers.nav import NavMPC, NavNLPPlanner

    return NavMPC(NavNLPPlanner(), units=units)


def _nav_no_mpc(scenario, p, units, view):
    from nomj.controllers.nav import NavMPC, NavOperatorPlanner

    return NavMPC(NavOperatorPlanner.shipped(), units=units)


BUILTINS: dict[str, Builtin] = {
    b.name: b
    for b in (
        Builtin(
            "open-loop",
            "plan once at the start (the operator, or --planner ipopt/fatrop) and track the plan",
            ("delivery", "maze", "unicycle"),
            (None, None),
            "nomj.controllers.open_loop",
            build=_open_loop,
            build_maze=_maze_open_loop,
            follows_route=False,
        ),
        Builtin(
            "no-mpc",
            "the paper's NO-MPC: replan with the neural operator every 0.8 s and on detections",
            ("delivery", "maze-free-start"),
            ("operator", None),
            "nomj.controllers.mpc",
            build=_no_mpc,
            build_maze=_maze_replanner,
            companions=True,
        ),
        Builtin(
            "no-mpc+nlp",
            "NO-MPC with an NLP safety layer for plans that enter an obstacle",
            ("delivery", "maze-free-start"),
            ("operator", "ipopt"),
            "nomj.controllers.mpc",
            build=_no_mpc,
            build_maze=_maze_replanner,
            companions=True,
        ),
        Builtin(
            "nlp-mpc",
            "MPC with the casadi NLP (IPOPT, warm-started, cold-start recoveries) in the loop",
            ("delivery",),
            ("ipopt", None),
            "nomj.controllers.mpc",
            build=_nlp_mpc,
            memory_s=math.inf,
        ),
        Builtin(
            "nav-nlp-mpc",
            "navigation MPC: a 3 s receding horizon on the global route (progress, contouring, wall and "
            "predicted-pedestrian barriers, speed reference), its NLP solved by IPOPT every 0.1 s, warm-started",
            ("delivery",),
            ("none", None),
            "nomj.controllers.nav",
            build=_nav_nlp_mpc,
            follows_route=False,
            plan_modules=NAV_MODULES,
        ),
        Builtin(
            "nav-no-mpc",
            "navigation MPC with the neural operator of the same local problem (trained on its cost, no solver "
            "data) in place of the NLP",
            ("delivery",),
            ("none", None),
            "nomj.controllers.nav",
            build=_nav_no_mpc,
            follows_route=False,
            plan_modules=(*NAV_MODULES, "nomj.operators", "nomj.fastpath"),
            checkpoints=(NAV_FAMILY,),
        ),
        Builtin(
            "route-pursuit",
            "the classical stack: a route on the known map re-planned around sensed pedestrians, pure pursuit, "
            "a repulsive field",
            ("delivery", "maze", "unicycle"),
            ("none", None),
            "nomj.controllers.baselines",
            build=_route_pursuit,
        ),
        Builtin(
            "dwa",
            "the Dynamic Window Approach (Fox, Burgard and Thrun 1997) within the robot's limits",
            ("delivery", "maze", "unicycle"),
            ("none", None),
            "nomj.controllers.baselines",
            build=_dwa,
        ),
        Builtin(
            "orca",
            "Optimal Reciprocal Collision Avoidance (van den Berg et al. 2011, RVO2): the robot and the sensed "
            "walkers as agents, the walls as obstacles, the route's carrot as preferred velocity, heading control",
            ("delivery", "maze"),
            ("none", None),
            "nomj.controllers.reactive",
            build=_orca,
            plan_modules=REACTIVE_MODULES,
        ),
        Builtin(
            "social-force",
            "the social force model (Helbing and Molnar 1995, the usual parameters): relaxation toward the "
            "route, elliptical repulsion of the sensed walkers, exponential repulsion of the walls",
            ("delivery", "maze"),
            ("none", None),
            "nomj.controllers.reactive",
            build=_social_force,
            plan_modules=REACTIVE_MODULES,
        ),
        Builtin(
            "mppi",
            "sampling MPC (MPPI, Williams et al. 2017) on the family's own cost J, batched, warm-started",
            ("delivery", "maze-free-start"),
            ("none", None),
            "nomj.controllers.baselines",
            build=_mppi,
        ),
    )
}


def register(builtin: Builtin) -> Builtin:
    """Add one of nomj's own kind of controller (one entry: everything nomj reads of it is a field of
    its :class:`Builtin`). Its name must be new; it is per process, as :func:`nomj.problems.registry.register`
    (docs/controllers.md: how a sweep's workers see it)."""
    if not isinstance(builtin, Builtin):
        raise ControllerError(f"controller: an entry must be a Builtin, got {type(builtin).__name__}")
    if builtin.name in BUILTINS:
        if BUILTINS[builtin.name] == builtin:
            return builtin
        raise ControllerError(f"controller: {builtin.name} is registered already")
    if ":" in builtin.name or "(" in builtin.name or not builtin.name.strip():
        raise ControllerError(f"controller: a registered name has no ':' or '(', got {builtin.name!r}")
    unknown = sorted(set(builtin.tasks) - set(TASK_KINDS))
    if unknown or isinstance(builtin.tasks, str):
        raise ControllerError(
            f"controller: {builtin.name}.tasks: unknown kind(s) {unknown}; valid: {', '.join(TASK_KINDS)}"
        )
    if builtin.build is None:
        raise ControllerError(f"controller: {builtin.name} has no builder (build)")
    BUILTINS[builtin.name] = builtin
    return builtin


@dataclass(frozen=True)
class Resolved:
    """A parsed and imported controller reference.

    Attributes:
        name: the canonical name (registered name or ``module:attr``).
        params: keyword parameters (sorted by key).
        builtin: the builtin entry, or None for a user's controller.
        factory: the class or factory of a user's controller.
        version: the declared version or a ``src-<hash>`` of its source.
        tasks: task kinds it runs.
    """

    name: str
    params: tuple = ()
    builtin: Builtin | None = None
    factory: Callable | None = field(default=None, compare=False)
    version: str = ""
    tasks: tuple[str, ...] = TASK_KINDS

    @property
    def canonical(self) -> str:
        if not self.params:
            return self.name
        return f"{self.name}({', '.join(f'{k}={v!r}' for k, v in self.params)})"

    def identity(self) -> dict:
        """What a sweep row's key holds of the controller."""
        return {"name": self.name, "params": {k: v for k, v in self.params}, "version": self.version}

    def build(self):
        """A new controller object of a user's reference (builtins are built by ``nomj.eval.episode.runner``)."""
        from nomj.sim.guard import user_interrupts

        try:
            with user_interrupts():
                obj = self.factory(**dict(self.params))
        except BaseException as exc:  # noqa: BLE001 - a controller's code: anything it raises is its fault
            raise ControllerError(f"controller: {self.canonical} could not be built ({_raised(exc)})") from None
        missing = [m for m in ("reset", "act") if not callable(getattr(obj, m, None))]
        if missing:
            raise ControllerError(
                f"controller: {self.canonical} built a {type(obj).__name__} without {' and '.join(missing)}(); "
                "a controller has reset(info) and act(observation) -> Action (nomj.api)"
            )
        return obj


def _raised(exc: BaseException) -> str:
    """What a controller's code raised, for a message; a real Ctrl-C of the user is re-raised
    (:mod:`nomj.sim.guard`), one the controller raised itself is its error."""
    from nomj.sim.guard import user_interrupted

    if isinstance(exc, KeyboardInterrupt) and user_interrupted():
        raise exc
    if isinstance(exc, SystemExit):
        return f"SystemExit, exit code {exc.code!r}"
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def parse(ref: str) -> tuple[str, tuple]:
    """``"name(key=value, ...)"`` -> (name, sorted (key, value) pairs)."""
    if not isinstance(ref, str) or not ref.strip():
        raise ControllerError(f"controller: must be a name or module:attr, got {ref!r}")
    ref = ref.strip()
    if "(" not in ref:
        return ref, ()
    if not ref.endswith(")"):
        raise ControllerError(f"controller: parameters go in parentheses at the end, name(key=value, ...); got {ref!r}")
    name, args = ref[: ref.index("(")].strip(), ref[ref.index("(") :]
    try:
        call = ast.parse(f"_{args}", mode="eval").body
    except SyntaxError as exc:
        raise ControllerError(f"controller: cannot read the parameters of {ref!r} ({exc.msg})") from None
    if not isinstance(call, ast.Call) or call.args:
        raise ControllerError(f"controller: parameters must be key=value pairs, got {args!r}")
    params = {}
    for kw in call.keywords:
        if kw.arg is None:
            raise ControllerError(f"controller: parameters must be key=value pairs, got {args!r}")
        if kw.arg in params:
            raise ControllerError(f"controller: parameter {kw.arg} of {name!r} is given twice")
        text = ast.get_source_segment(f"_{args}", kw.value) or ast.unparse(kw.value)
        if isinstance(kw.value, ast.Name):
            raise ControllerError(
                f"controller: parameter {kw.arg} of {name!r} is the bare word {text}; quote a string "
                f"({kw.arg}='{text}'); booleans are True and False"
            )
        try:
            value = ast.literal_eval(kw.value)
        except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
            value = _NOT_LITERAL
        why = _not_plain(value)
        if why:
            raise ControllerError(
                f"controller: parameter {kw.arg} of {name!r} must be a literal (a finite number, a quoted string, "
                f"True/False/None, or a list, tuple or dict of those), got {text!r}{why}"
            )
        params[kw.arg] = value
    return name, tuple(sorted(params.items()))


_NOT_LITERAL = object()


def _not_plain(v, depth: int = 0) -> str:
    """Why ``v`` is not a parameter value (module docstring), or ``""``."""
    if v is None or isinstance(v, (bool, int, str)):
        return ""
    if isinstance(v, float):
        return "" if math.isfinite(v) else " (not a finite number)"
    if isinstance(v, (list, tuple)) and depth < 8:
        return next((w for w in (_not_plain(x, depth + 1) for x in v) if w), "")
    if isinstance(v, dict) and depth < 8:
        return next((w for w in (_not_plain(x, depth + 1) for x in (*v, *v.values())) if w), "")
    return " (not a literal)" if v is _NOT_LITERAL else f" (a {type(v).__name__})"


def split(refs: str) -> list[str]:
    """A comma-separated list of controller references (commas inside parentheses belong to a
    reference's parameters): ``"no-mpc,m:C(a=1, b=2)"`` -> ``["no-mpc", "m:C(a=1, b=2)"]``."""
    out, depth, cur = [], 0, ""
    for ch in refs:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    out.append(cur.strip())
    return [r for r in out if r]


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def names() -> list[str]:
    """Every registered name: nomj's own, then those of installed packages."""
    return [*BUILTINS, *sorted(n for n in _entry_points() if n not in BUILTINS)]


def _import_attr(name: str):
    module_name, _, attr = name.partition(":")
    if not module_name or not attr:
        raise ControllerError(f"controller: {name!r} is not module:attr")
    from nomj.sim.guard import user_interrupts

    with user_interrupts():
        return _import_attr_guarded(name, module_name, attr)


def _import_attr_guarded(name: str, module_name: str, attr: str):
    try:
        # relative to the directory the user ran nomj in (a Ray worker runs elsewhere: NOMJ_WORKDIR)
        base = os.environ.get("NOMJ_WORKDIR") or os.getcwd()
        if module_name.endswith(".py"):
            path = (Path(base) / module_name).resolve()
            if not path.is_file():
                raise ControllerError(f"controller: no such file {module_name!r} (in {name!r})")
            mod_name = "nomj_user_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
            module = sys.modules.get(mod_name)
            if module is None:
                spec = importlib.util.spec_from_file_location(mod_name, path)
                module = importlib.util.module_from_spec(spec)
                sys.modules[mod_name] = module
                try:
                    spec.loader.exec_module(module)
                except BaseException:
                    del sys.modules[mod_name]
                    raise
        else:
            if base not in sys.path:  # as `python -m`: the working directory is importable
                sys.path.insert(0, base)
            module = importlib.import_module(module_name)
    except ControllerError:
        raise
    except BaseException as exc:  # noqa: BLE001 - any import failure is the reference's, SystemExit too
        raise ControllerError(f"controller: cannot import {module_name!r} for {name!r} ({_raised(exc)})") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ControllerError(f"controller: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ControllerError(f"controller: {name!r} is not a class or factory (a {type(obj).__name__})")
    return obj


@functools.lru_cache(maxsize=64)
def _source_hash(obj) -> str:
    """``src-<hash>`` of the code of the file that defines ``obj``: its syntax tree without
    docstrings (comments are not in it), so that editing prose does not retire a sweep's rows and
    any change of code does."""
    try:
        src = Path(inspect.getsourcefile(obj)).read_text()
    except (TypeError, OSError):
        return "src-" + hashlib.sha256(repr(obj).encode()).hexdigest()[:12]
    return _code_hash(src)


def _code_hash(src: str) -> str:
    """``src-<hash>`` of a file's syntax tree without docstrings (:func:`_source_hash`)."""
    try:
        tree = ast.parse(src)
    except SyntaxError:
        return "src-" + hashlib.sha256(src.encode()).hexdigest()[:12]
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(getattr(body[0], "value", None), ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return "src-" + hashlib.sha256(ast.dump(tree).encode()).hexdigest()[:12]


#: the modules that compute a builtin's plans besides its own: the planners and their compiled twins
#: (a change in how a plan is computed changes rows, so it retires them as a change of the controller does)
PLAN_MODULES = ("nomj.planners", "nomj.fastpath", "nomj.fastcost")


@functools.cache
def _builtin_version(b: Builtin) -> str:
    """``src-<hash>`` of a builtin's module, of this registry (its entry and builder: memory,
    options, companions) and, for those that plan with nomj's planners, of :data:`PLAN_MODULES`
    (each as :func:`_source_hash` hashes a file)."""
    modules = [b.module, __name__, *b.plan_modules] + (
        list(PLAN_MODULES) if b.planners[0] != "none" or b.planners[1] else []
    )
    # found, not imported: a sweep's main process resolves controllers and never imports torch
    hashes = [_code_hash(Path(importlib.util.find_spec(m).origin).read_text()) for m in modules]
    if len(hashes) == 1:
        return hashes[0]
    return "src-" + hashlib.sha256(" ".join(hashes).encode()).hexdigest()[:12]


#: the modules of the public door that a user's controller builds on (:func:`nomj.api.mpc`,
#: :func:`nomj.api.nav_mpc` wrap its planner in nomj's MPCs) and nomj's planners it may call: a change in
#: them changes that controller's rows
DOOR_MODULES = ("nomj.api", "nomj.controllers.mpc", "nomj.controllers.nav", *PLAN_MODULES)


@functools.lru_cache(maxsize=64)
def _user_version(obj) -> str:
    """A user's controller: ``src-<hash>`` of its file (:func:`_source_hash`) and, when that file imports
    nomj, of :data:`DOOR_MODULES` too. Until 2026-12-24 it was of the file alone, and a controller built
    on ``nav_mpc`` (``examples/nav_pursuit.py``) resumed rows that an older navigation MPC had driven."""
    own = _source_hash(obj)
    module = inspect.getmodule(obj)
    if module is None or not _imports_nomj(module):
        return own
    hashes = [own, *(_code_hash(Path(importlib.util.find_spec(m).origin).read_text()) for m in DOOR_MODULES)]
    return "src-" + hashlib.sha256(" ".join(hashes).encode()).hexdigest()[:12]


def _imports_nomj(module) -> bool:
    """Whether ``module``'s names include a nomj module or something defined in one."""
    for value in vars(module).values():
        home = value.__name__ if inspect.ismodule(value) else getattr(value, "__module__", None)
        if isinstance(home, str) and (home == "nomj" or home.startswith(("nomj.", "controllers."))):
            return True
    return False


def resolve(ref: str) -> Resolved:
    """Parse and import a controller reference (module docstring); :class:`ControllerError` if it
    cannot be, naming the reference and what is valid."""
    name, params = parse(ref)
    if name in BUILTINS:
        b = BUILTINS[name]
        if params:
            raise ControllerError(
                f"controller: {name} takes no parameters; its options are the episode spec's fields "
                "(nomj episode --help)"
            )
        return Resolved(name, (), b, None, _builtin_version(b), b.tasks)
    if ":" in name:
        factory = _import_attr(name)
    else:
        eps = _entry_points()
        if name not in eps:
            raise ControllerError(
                f"controller: unknown controller {name!r}; registered: {', '.join(names())}; "
                "or give module:attr (a class or factory)"
            )
        try:
            factory = eps[name].load()
        except BaseException as exc:  # noqa: BLE001
            raise ControllerError(
                f"controller: the entry point {name!r} ({eps[name].value}) failed to load ({_raised(exc)})"
            ) from None
    version = getattr(factory, "version", None)
    if version is not None and not isinstance(version, (str, int)):
        raise ControllerError(f"controller: {name}.version must be a string, got {version!r}")
    tasks = getattr(factory, "tasks", TASK_KINDS)
    if isinstance(tasks, str) or not isinstance(tasks, (tuple, list)):
        raise ControllerError(
            f"controller: {name}.tasks must be a tuple of task kinds ({', '.join(TASK_KINDS)}), got {tasks!r}"
        )
    tasks = tuple(tasks)
    unknown = sorted(set(tasks) - set(TASK_KINDS))
    if unknown:
        raise ControllerError(f"controller: {name}.tasks: unknown kind(s) {unknown}; valid: {', '.join(TASK_KINDS)}")
    try:
        inspect.signature(factory).bind(**dict(params))
    except TypeError as exc:
        raise ControllerError(f"controller: {name} does not take the parameters {dict(params)} ({exc})") from None
    except ValueError:  # no signature (a builtin callable): checked when built
        pass
    return Resolved(name, params, None, factory, str(version) if version is not None else _user_version(factory), tasks)


def check(resolved: Resolved, kinds: set[str], family: str) -> None:
    """Refuse a controller on a family whose task kinds it does not run."""
    if not kinds & set(resolved.tasks):
        raise ControllerError(
            f"controller: {resolved.name} runs {', '.join(resolved.tasks)} tasks, not {family} ({', '.join(sorted(kinds))})"
        )
