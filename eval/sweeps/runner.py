"""Sweeps that lose nothing: many episodes, one row each, appended the moment it is finished.

A sweep is a list of jobs, each an :class:`~nomj.eval.episode.runner.EpisodeSpec` and the labels it is
reported under (axis, level, setting). Its folder holds:

* ``rows.jsonl`` — one JSON row per finished episode, keyed by :func:`spec_key` (a hash of the
  full spec, physics and disturbances included), written by the main process only, flushed and
  fsynced per row. A re-run skips every key already there (resume is the default for an
  existing folder), so Ctrl-C, a killed main process or a killed worker leave every finished
  row on disk and resuming gives the rows of an uninterrupted sweep (episodes are deterministic
  functions of their spec; only the timing fields of :data:`nomj.metrics.TIMING_FIELDS` differ). A torn last
  line (the process killed mid-write) is cut off on resume.
* ``sweep.json`` — what the sweep was asked to do (the CLI's arguments, the base spec, the jobs'
  labels), written before any work starts.

Reference times ``T*`` (the full-information NLP on the robot's view of the task) are solved once
per task, in the same workers, before the episodes, and cached by task hash in
``runs/cache/reference_times.json`` (:class:`~nomj.eval.episode.limits.ReferenceCache`).

Backends: ``pool`` — worker processes of this machine (spawned, one torch thread each); a worker
that dies (segfault, OOM kill, ``os._exit``) is replaced, and its episode is recorded as a fault
with the exit code; ``ray`` — the same episode function as Ray tasks on a local or remote Ray
cluster (``pip install 'nomj[ray]'``), a crashed task recorded the same way. Both give the same
rows on the same jobs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import signal
import sys
import time
import traceback
from collections import deque
from pathlib import Path

from nomj import metrics
from nomj.jsonio import dumps, write_json
from nomj.sim.guard import STUCK_GRACE_S

#: row fields that measure this machine, not the episode: excluded when rows are compared; and the
#: safety and comfort measurements of every row (both declared in :mod:`nomj.metrics`)
ROW_VERSION = 2  # 2: the key holds the controller's identity
#: the code that decides an episode besides its controller (whose identity the key holds already):
#: the simulation, the problems and their tasks, units, the modelled compute, the episode's set-up
#: and its limits and score, and the MJCF scenes. A change of any (syntax trees without docstrings,
#: as a controller's source is hashed) changes every key: rows of another world are never resumed.
WORLD_MODULES = (
    "nomj.sim",
    "nomj.api.types",
    "nomj.problems",
    "nomj.units",
    "nomj.plan",
    "nomj.compute",
    "nomj.eval.episode.runner",
    "nomj.eval.episode.spec",
    "nomj.eval.episode.limits",
    "nomj.scenes",
)
BACKENDS = ("pool", "ray")

_IN_WORKER = False
_PLANNERS: dict = {}


def spec_key(spec, suite: str | None = None) -> str:
    """A stable hash of everything that decides a row: the full episode spec, the controller's
    identity (its canonical name, parameters and declared version or source hash:
    :func:`nomj.controllers.registry.Resolved.identity`), the world's code (:func:`world_digest`),
    the row format's version, and the digest of the suite the row was run for
    (:meth:`nomj.eval.board.suites.Suite.digest`), when it was."""
    from nomj.eval.episode.spec import resolve_controller

    payload = json.dumps(
        {
            **({"suite": suite} if suite else {}),
            "row_version": ROW_VERSION,
            "world": world_digest(),
            "spec": _decisive(spec),
            "controller": resolve_controller(spec.controller).identity(),
            "operators": operator_hashes(spec),
            **({"calibration": _calibration_digest(spec.compute_calibration)} if spec.compute == "modelled" else {}),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


@functools.cache
def world_digest() -> str:
    """The digest of :data:`WORLD_MODULES`' files (a package's every ``.py``; the scenes' ``.xml``
    byte for byte), found, not imported (a sweep's main process never imports torch)."""
    import importlib.util

    from nomj.controllers.registry import _code_hash

    parts = []
    for name in WORLD_MODULES:
        spec = importlib.util.find_spec(name)
        origin = Path(spec.origin)
        files = (
            sorted(origin.parent.glob("*.py")) + sorted(origin.parent.glob("*.xml"))
            if spec.submodule_search_locations
            else [origin]
        )
        for f in files:
            text = f.read_text()
            h = _code_hash(text) if f.suffix == ".py" else hashlib.sha256(text.encode()).hexdigest()[:12]
            parts.append(f"{name}/{f.name}:{h}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _decisive(spec) -> dict:
    """The spec's fields that decide its row: all of them, but the calibration file outside ``modelled``
    compute (so that its field, added later, left the keys of every other row as they were)."""
    d = dataclasses.asdict(spec)
    if spec.compute != "modelled":
        d.pop("compute_calibration", None)
    return d


def _calibration_digest(path: str) -> str:
    """The digest of a ``modelled`` spec's calibration file: a recalibration never resumes old rows."""
    from nomj.compute import digest

    return digest(path or None)


def operator_hashes(spec) -> dict:
    """The content hashes of the operator checkpoints nomj's controller of ``spec`` plans with
    (its planner family's, the companions'; ``spec.checkpoint`` when given): a retrained operator
    never resumes the rows of the old one. Empty for controllers without an operator."""
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.eval.episode.spec import scenario_of

    sc = scenario_of(spec)
    out = {}
    builtin = getattr(sc.controller, "builtin", None)
    for fam in getattr(builtin, "checkpoints", ()):  # a controller that plans with an operator on its own
        path = shipped_checkpoint(fam)
        out[fam] = _weights_hash(str(path.resolve()), path.stat().st_mtime_ns)
    main, fallback = sc.planner_kinds
    if "operator" not in (main, fallback):
        return out
    for i, fam in enumerate((sc.planner_id, *sc.companion_families)):
        path = Path(spec.checkpoint) if (i == 0 and spec.checkpoint) else shipped_checkpoint(fam)
        out[fam] = _weights_hash(str(path.resolve()), path.stat().st_mtime_ns)
    return out


@functools.lru_cache(maxsize=64)
def _weights_hash(path: str, mtime_ns: int) -> str:
    side = Path(path + ".json")
    if side.is_file():
        try:
            h = json.loads(side.read_text()).get("weights_sha256")
        except ValueError:
            h = None
        if h:
            return h
    import torch

    return json.loads(torch.load(path, map_location="cpu", weights_only=True)["meta_json"]).get("weights_sha256", "")


@dataclasses.dataclass
class Job:
    """One episode of a sweep: its spec, the labels it is reported under, its key."""

    spec: object
    labels: dict = dataclasses.field(default_factory=dict)

    @functools.cached_property
    def key(self) -> str:
        """:func:`spec_key` of the job, computed once (a sweep reads it five times a job, and each
        resolves the controller and hashes the whole spec: ~1 ms, 0.9 s of a 200-episode sweep's
        start); a job's spec and labels are not changed after it is made."""
        return spec_key(self.spec, self.labels.get("suite_digest"))


# ---- what a worker runs ---------------------------------------------------------------------
def _planners(spec):
    """The planners of a spec's controller, built once per worker process and reused (None for a
    user's controller)."""
    from nomj.eval.episode.runner import make_planners
    from nomj.eval.episode.spec import scenario_of

    if scenario_of(spec).planner_kinds[0] is None:
        return None
    key = (
        scenario_of(spec).planner_id,
        spec.checkpoint,
        scenario_of(spec).planner_kinds,
        scenario_of(spec).companion_families,
    )
    if key not in _PLANNERS:
        _PLANNERS[key] = make_planners(spec)
    return _PLANNERS[key]


def episode_row(payload: dict) -> dict:
    """Run one job (``{"spec", "labels", "key", "t_ref", "task"}``: ``task`` the task the main process
    drew for the T* key, or None) and return its row. Never raises for
    an episode's own failure: a fault is a row."""
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec, scenario_of

    spec = EpisodeSpec.from_dict(payload["spec"])
    if payload.get("task") is not None:  # sampled once, by the main process (its T* key)
        scenario_of(spec).with_task(payload["task"])
    if spec.fault_injection == "kill-worker" and _IN_WORKER:
        os._exit(7)
    t0 = time.perf_counter()
    try:
        ep = run(
            spec,
            out_root=payload.get("video_root") or "runs",
            progress=False,
            planners=_planners(spec),
            write=bool(spec.video),
            t_ref=payload.get("t_ref"),
        )
    except Exception as exc:  # noqa: BLE001 - a failed episode is a recorded outcome
        return fault_row(
            payload, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}", time.perf_counter() - t0
        )
    from nomj.eval.episode.limits import route_time, t_star_ratio
    from nomj.eval.episode.limits import score as episode_score

    m = ep.metrics
    t_ref = m.get("reference_time_s")
    t_route = route_time(ep.task)
    computed = {  # the row's own fields (source "row" in nomj.metrics)
        "collision_with": m["collision_with"] or "",
        "collision_fault": m.get("collision_fault") or "",
        "fault": (m["fault"] or "").split("\n")[0],
        "score": episode_score(m["success"], m["time_to_goal_s"], t_route),
        "route_time_s": t_route,
        "t_star_ratio": t_star_ratio(m["success"], m["time_to_goal_s"], t_ref),
        "n_pedestrians": len(getattr(ep.task, "bumps", ())),
        "brakes": m.get("brakes", 0),
        "run_dir": str(ep.run_dir) if ep.run_dir else "",
        "wall_time_s": time.perf_counter() - t0,
    }
    row = _row_head(payload, spec)
    for f in metrics.EPISODE_FIELDS:
        row[f.name] = computed[f.name] if f.source == "row" else m.get(f.name)
    return row


def _row_head(payload: dict, resolved=None) -> dict:
    """The row's head fields (:data:`nomj.metrics.HEAD_FIELDS`); ``resolved``: the payload's spec,
    when the caller has it already."""
    from nomj.eval.episode.axes import axis_values
    from nomj.eval.episode.spec import EpisodeSpec

    spec = payload["spec"]
    return {
        "key": payload["key"],
        **payload.get("labels", {}),
        "controller": spec["controller"],
        "controller_identity": payload.get("controller_identity"),
        "seed": spec["seed"],
        "family": spec["family"],
        "sensing": spec["sensing"],
        "axes": axis_values(resolved or EpisodeSpec.from_dict(spec)),
        "spec": spec,
    }


def fault_row(payload: dict, reason: str, wall: float | None = None) -> dict:
    """The row of an episode that did not finish: ``termination = "fault"`` and why."""
    row = _row_head(payload)
    row.update(
        {
            "success": False,
            "termination": "fault",
            "collision_with": "",
            "collision_fault": "",
            "fault": reason.split("\n")[0],
            "fault_detail": reason,
            "score": 0.0,
            "wall_time_s": wall,
        }
    )
    return row


def reference_entry(payload: dict) -> float | None:
    """``T*`` (s) of the task of ``payload["spec"]`` (a worker job of the reference phase)."""
    from nomj.eval.episode.limits import reference_time
    from nomj.eval.episode.spec import EpisodeSpec, scenario_of
    from nomj.problems import make
    from nomj.solvers import NLPSolver

    spec = EpisodeSpec.from_dict(payload["spec"])
    scenario = scenario_of(spec)
    if payload.get("task") is not None:
        scenario.with_task(payload["task"])
    task, fam = scenario.task, scenario.planner_id
    key = ("reference", fam)
    if key not in _PLANNERS:  # the NLP is built once per worker and re-solved (building it costs ~0.3 s)
        _PLANNERS[key] = NLPSolver(make(fam), "ipopt")
    return reference_time(spec, task, _PLANNERS[key])


_FUNCTIONS = {"episode": episode_row, "reference": reference_entry}


def _call(name: str, payload: dict):
    global _IN_WORKER
    _IN_WORKER = True
    return _FUNCTIONS[name](payload)


#: the BLAS / OpenMP thread pools of a worker, read by numpy's OpenBLAS and torch when the spawned
#: process loads them: one thread each; at their defaults workers oversubscribe the cores and a
#: replan slows many times over (docs/results.md).
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def child_threads(threads: int):
    """Processes spawned inside this block start with ``threads`` BLAS / OpenMP threads."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: str(threads) for k in THREAD_ENV})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """End this worker when its main process is gone (killed by a signal it cannot catch, the
    worker would otherwise finish its episode — minutes of NLP-MPC — as an orphan)."""
    import threading

    parent = os.getppid()

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="nomj-parent-watch").start()


def _worker_main(conn, threads: int, beacon=None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    _exit_with_parent()
    if beacon is not None:  # each controller call's deadline, for the main process to watch
        from nomj.sim.guard import set_beacon

        set_beacon(beacon)
    # torch is not imported here: NO-MPC's planners read their checkpoints without it and plan through
    # compiled twins (a faster worker start: docs/results.md). A job that imports it
    # finds its threads already set by the environment (child_threads), and they are set again below.
    torch_set = False
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the main process is gone
            return
        if msg is None:  # done: every result was sent; the interpreter's teardown (torch, numba,
            # ~0.5 s a worker, measured) would only hold up the sweep's end
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(0)
        name, payload = msg
        try:
            out = ("ok", _call(name, payload))
        except Exception as exc:  # noqa: BLE001
            out = ("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}")
        if not torch_set and "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(threads)
            torch_set = True
        conn.send(out)


# ---- backends -------------------------------------------------------------------------------
class ProcessPool:
    """``workers`` spawned processes; :meth:`map` yields ``(item, status, value)`` as jobs finish.
    ``status`` is ``"ok"``, ``"error"`` (the function raised; value = traceback), ``"died"``
    (the worker process ended; value = its exit code) or ``"stuck"`` (a controller call of the
    worker ran :data:`nomj.sim.guard.STUCK_GRACE_S` past its call limit without coming back: the
    worker was stopped; value = seconds past the limit) — the worker is then replaced. Each worker
    publishes its calls' deadlines in a shared value (:func:`nomj.sim.guard.set_beacon`)."""

    def __init__(self, workers: int, threads: int = 1):
        import multiprocessing as mp

        self.ctx = mp.get_context("spawn")
        self.n, self.threads = workers, threads
        self.procs: list = []

    def _start(self):
        parent, child = self.ctx.Pipe()
        beacon = self.ctx.RawValue("d", 0.0)
        p = self.ctx.Process(target=_worker_main, args=(child, self.threads, beacon), daemon=True)
        with child_threads(self.threads):
            p.start()
        child.close()
        return [p, parent, None, beacon]

    def warm(self, n: int) -> None:
        """Start up to ``n`` workers now: their imports (~1.4 s) overlap the caller's own set-up."""
        while len(self.procs) < min(self.n, n):
            self.procs.append(self._start())

    def map(self, name: str, items):
        from multiprocessing.connection import wait

        todo = deque(items)
        while len(self.procs) < min(self.n, len(todo)):  # workers stay up between maps (spawn costs ~4 s)
            self.procs.append(self._start())
        done = False
        try:
            for w in self.procs:
                self._assign(w, name, todo)
            while any(w[2] is not None for w in self.procs):
                stuck = [w for w in self.procs if w[2] is not None and self._stuck(w)]
                for w in stuck:  # a controller call that never came back: its worker is stopped
                    item, over = w[2], time.monotonic() - w[3].value
                    w[0].kill()
                    w[0].join(5)
                    w[1].close()
                    w[:] = self._start()
                    yield item, "stuck", over
                    self._assign(w, name, todo)
                if stuck:
                    continue
                busy = [w for w in self.procs if w[2] is not None]
                handles = {}
                for w in busy:  # each handle remembers the process it belongs to
                    handles[w[1]] = (w, w[0])
                    handles[w[0].sentinel] = (w, w[0])
                for h in wait(list(handles), timeout=1.0):
                    w, proc = handles[h]
                    # a dead worker's pipe and sentinel come ready together: once the first has
                    # replaced the process (and the slot has a new job), the second is stale and must
                    # not be read as the new process's death
                    if w[0] is not proc or w[2] is None:
                        continue
                    item = w[2]
                    # the connection is readable (a result), or the process ended; poll() is also
                    # true at the EOF of a dead worker, so a failed read is that worker's death
                    try:
                        if h is not w[1] and not w[1].poll():
                            raise EOFError
                        status, value = w[1].recv()
                    except (EOFError, OSError):
                        w[0].join(5)
                        status, value = "died", w[0].exitcode
                    if status == "died":
                        w[1].close()
                        w[:] = self._start()
                    else:
                        w[2] = None
                    yield item, status, value
                    self._assign(w, name, todo)
            done = True
        finally:
            if not done:  # interrupted (Ctrl-C, the consumer stopped): no worker keeps running
                self.close()

    @staticmethod
    def _stuck(w) -> bool:
        """The worker's controller call is :data:`STUCK_GRACE_S` past its limit, and no result waits."""
        deadline = w[3].value
        return bool(deadline) and time.monotonic() > deadline + STUCK_GRACE_S and not w[1].poll()

    @staticmethod
    def _assign(w, name, todo):
        if todo and w[2] is None:
            item = todo.popleft()
            w[1].send((name, item))
            w[2] = item

    def close(self):
        for _proc, conn, *_ in self.procs:
            try:
                conn.send(None)
            except (OSError, ValueError):
                pass
        for p, conn, *_ in self.procs:
            p.join(0.5)
            if p.is_alive():
                p.kill()
                p.join(1)
            conn.close()
        self.procs = []


class InlinePool:
    """Jobs in this process, one after another (``--workers 0``: debugging, profiling). Torch runs
    on one thread meanwhile, as in the workers: operator outputs depend on the thread count in
    the last bits, and rows must not depend on the backend."""

    def map(self, name, items):
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for item in items:
                try:
                    yield item, "ok", _FUNCTIONS[name](item)
                except Exception as exc:  # noqa: BLE001
                    yield item, "error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"
        finally:
            torch.set_num_threads(threads)

    def close(self):
        pass


def _ray_task(name: str, payload: dict):
    import torch

    torch.set_num_threads(1)
    return _call(name, payload)


class RayPool:
    """The same jobs as Ray tasks (``max_retries=0``: a crashed worker is a recorded fault, not a
    silent re-run). Starts a local Ray instance with ``workers`` CPUs, or joins ``address``."""

    def __init__(self, workers: int, address: str | None = None):
        try:
            import ray
        except ImportError as exc:
            raise ValueError("backend: 'ray' needs Ray: pip install 'nomj[ray]'") from exc
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            kw = {"address": address} if address else {"num_cpus": workers}
            ray.init(
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                # a user's controller (module:attr, file.py:attr) is found from the directory nomj runs in
                runtime_env={
                    "env_vars": {
                        **{k: "1" for k in THREAD_ENV},
                        "NOMJ_WORKDIR": os.getcwd(),
                        "PYTHONPATH": os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH")) if p),
                    }
                },
                **kw,
            )
        self.remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)

    def map(self, name, items):
        ray = self.ray
        refs = {self.remote.remote(name, item): item for item in items}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    item = refs.pop(ref)
                    try:
                        yield item, "ok", ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        yield item, "error", str(exc)
                    except (ray.exceptions.WorkerCrashedError, ray.exceptions.RayError) as exc:
                        yield item, "died", f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)

    def close(self):
        if self.started:
            self.ray.shutdown()


def make_pool(backend: str, workers: int, address: str | None = None):
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "ray":
        return RayPool(max(workers, 1), address)
    if address:
        raise ValueError("address: only the ray backend joins a cluster")
    return InlinePool() if workers == 0 else ProcessPool(workers)


# ---- the sweep ------------------------------------------------------------------------------
class RowLog:
    """``rows.jsonl``: read the finished keys (cutting a torn last line), append rows durably."""

    def __init__(self, path, repair: bool = True):
        """``repair``: cut a torn last line off the file (a writer resuming); a reader leaves the
        file alone and skips it. Either way it says so."""
        self.path = Path(path)
        self.rows: list[dict] = []
        self.torn = False
        if self.path.exists():
            raw = self.path.read_bytes()
            good = raw if raw.endswith(b"\n") or not raw else raw[: raw.rfind(b"\n") + 1]
            if len(good) != len(raw):
                self.torn = True
                action = "cut off" if repair else "left out (resume the sweep to repair the file)"
                print(f"{self.path}: its last line is torn (a write was interrupted); {action}")
                if repair:
                    self.path.write_bytes(good)
            for i, line in enumerate(good.decode(errors="replace").splitlines(), 1):
                if line.strip():
                    try:
                        row = json.loads(line)
                    except ValueError as exc:
                        raise ValueError(f"{self.path}:{i}: not a JSON row ({exc}); fix or remove the line") from None
                    check_row(row, f"{self.path}:{i}")
                    self.rows.append(row)
        #: finished keys; a row the harness lost (its worker died or raised) is not finished: a
        #: re-run runs it again, and its new row replaces the old one
        self.keys = {r["key"] for r in self.rows if not lost(r)}

    def append(self, row: dict) -> None:
        with open(self.path, "a") as fh:
            fh.write(dumps(row) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        self.rows.append(row)
        if not lost(row):
            self.keys.add(row["key"])


#: every way an episode ends (nomj.sim.simulation.Simulation)
TERMINATIONS = ("goal", "collision", "left_arena", "timeout", "fault", "nan")


def check_row(row, where: str) -> None:
    """A row as its writer wrote it: a key, a boolean success that agrees with its termination,
    finite numbers where numbers go; anything else is refused naming the file and line."""
    if not isinstance(row, dict) or not isinstance(row.get("key"), str):
        raise ValueError(f"{where}: not a sweep row (no key)")
    if not isinstance(row.get("success"), bool):
        raise ValueError(f"{where}: success must be true or false, got {row.get('success')!r}")
    if row.get("termination") not in TERMINATIONS:
        raise ValueError(f"{where}: termination {row.get('termination')!r} is not one of {', '.join(TERMINATIONS)}")
    if row["success"] != (row["termination"] == "goal"):
        raise ValueError(f"{where}: success {row['success']} disagrees with termination {row['termination']!r}")
    if isinstance(row.get("score"), (int, float)) and not isinstance(row["score"], bool) and not 0 <= row["score"] <= 1:
        raise ValueError(f"{where}: score must lie in [0, 1], got {row['score']!r}")
    for k in ("score", "time_to_goal_s", "min_clearance_m", "gap_max_m", "path_length_m"):
        v = row.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ValueError(f"{where}: {k} must be a number or null, got {v!r}")


#: the fault messages of rows whose episode the harness lost, not the episode's own outcome
LOST = ("worker died", "worker error")


def lost(row: dict) -> bool:
    """Whether a row records the harness losing its episode (a worker that died or raised)."""
    return row.get("termination") == "fault" and str(row.get("fault", "")).startswith(LOST)


def check_out_dir(out_dir, resume: bool) -> Path:
    """Create (or, resuming, reuse) the sweep folder; refuse a non-empty one without resume."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {str(out)!r} exists and is not a folder")
    if out.exists() and (out / "rows.jsonl").exists() and not resume:
        raise ValueError(f"out: {str(out)!r} already holds a sweep; resume it (the default) or choose another folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"out: cannot write to {str(out)!r}: {exc}") from exc
    return out


def _differences(a, b, prefix="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]} {a!r} there, {b!r} here"]


def check_same_sweep(out: Path, meta: dict, has_rows: bool) -> None:
    """A sweep folder holds one sweep: refuse to add rows of another command or base spec (its
    report would pool them as one), naming the first differences."""
    path = out / "sweep.json"
    if not has_rows or not path.is_file():
        return
    from nomj.jsonio import read_json

    try:
        old = read_json(path)
    except ValueError as exc:
        raise ValueError(f"out: {path} is not a sweep description ({exc}); choose another folder") from None
    ignore = ("seed", "controller")  # a sweep's jobs differ in these; the rest is the sweep
    base_old = {k: v for k, v in (old.get("base") or {}).items() if k not in ignore}
    base_new = {k: v for k, v in (meta.get("base") or {}).items() if k not in ignore}
    from nomj.eval.episode.spec import EpisodeSpec

    defaults = dataclasses.asdict(EpisodeSpec())
    for k in set(base_new) - set(base_old):  # a field added to the spec since, at its default: the same sweep
        if base_new[k] == defaults.get(k):
            del base_new[k]
    diff = _differences(
        {"command": old.get("command"), "base": base_old}, {"command": meta.get("command"), "base": base_new}
    )
    if diff:
        shown = "; ".join(diff[:3]) + (f"; and {len(diff) - 3} more" if len(diff) > 3 else "")
        raise ValueError(f"out: {str(out)!r} holds another sweep ({shown}); choose another folder")


def nominal_sweep(command: str, controllers, episodes: int, seed: int, base, out_dir, **run_kw) -> list[dict]:
    """``episodes`` seeded episodes (seeds ``seed..seed+episodes-1``) per controller of ``base``,
    the same tasks for each controller, as a sweep labelled ``setting = nominal``: the rows."""
    jobs = [
        Job(dataclasses.replace(base, controller=c, seed=seed + i), {"setting": "nominal"})
        for c in controllers
        for i in range(episodes)
    ]
    meta = {
        "command": command,
        "controllers": list(controllers),
        "episodes": episodes,
        "seed": seed,
        "base": dataclasses.asdict(base),
    }
    return run_sweep(jobs, out_dir, meta=meta, **run_kw)


def run_sweep(
    jobs: list[Job],
    out_dir,
    workers: int | None = None,
    backend: str = "pool",
    address: str | None = None,
    progress: bool = True,
    resume: bool = True,
    meta: dict | None = None,
    video_root=None,
) -> list[dict]:
    """Run every job not already in ``out_dir/rows.jsonl``; return all rows of ``jobs``.

    Validates every spec, the backend and the folder before any work starts."""
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers < 0:
        raise ValueError(f"workers: must be >= 0, got {workers}")
    for job in jobs:
        job.spec.validate()
    from nomj.eval.episode.spec import resolve_controller

    for ref in sorted({j.spec.controller for j in jobs}):  # a user's controller is built once here: errors now
        resolved = resolve_controller(ref)
        if resolved.builtin is None:
            resolved.build()
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError("jobs: two jobs have the same spec (a sweep runs each episode once)")
    out = check_out_dir(out_dir, resume)
    if backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("backend: 'ray' needs Ray: pip install 'nomj[ray]'")
    elif backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    log = RowLog(out / "rows.jsonl")
    check_same_sweep(out, meta or {}, bool(log.rows))
    write_json(out / "sweep.json", {**(meta or {}), "jobs": len(jobs)})
    todo = [j for j in jobs if j.key not in log.keys]
    if progress and len(todo) < len(jobs):
        print(f"resuming {out}: {len(jobs) - len(todo)} of {len(jobs)} episodes already done")
    if not todo:
        return _rows_of(log, keys)

    pool = make_pool(backend, workers, address)
    if hasattr(pool, "warm"):  # the workers start while the tasks below are drawn
        pool.warm(len(todo))
    try:
        return _sweep(pool, log, jobs, todo, keys, out, video_root, progress)
    finally:
        pool.close()


def _sweep(pool, log, jobs, todo, keys, out, video_root, progress) -> list[dict]:
    from tqdm import tqdm

    from nomj.eval.episode.limits import ReferenceCache
    from nomj.eval.episode.spec import resolve_controller, scenario_of
    from nomj.problems import make

    # reference times, once per task (the cache is keyed by task and planner config)
    t_ref: dict[str, float | None] = {}
    caches: dict[str, ReferenceCache] = {}
    ref_jobs: dict[str, dict] = {}
    task_of: dict[str, str] = {}
    problems: dict = {}
    task_keys: dict = {}  # Scenario.task_ident() -> cache key: one task under every physics setting
    tasks: dict = {}  # Scenario.task_ident() -> the task, sampled here once and handed to the workers
    task_for: dict = {}  # job key -> its task (the jobs whose T* is needed)
    for j in todo:
        spec = j.spec
        if spec.family not in problems:
            problems[spec.family] = make(spec.family)
        if spec.max_time or not problems[spec.family].free_time:
            continue
        scenario = scenario_of(spec)
        fam = scenario.planner_id
        if fam not in caches:
            caches[fam] = ReferenceCache(make(fam))
        cache = caches[fam]
        ident = scenario.task_ident()
        if ident not in task_keys:
            task_keys[ident] = scenario.reference_key(cache)
            tasks[ident] = scenario.task
        tkey = task_of[j.key] = task_keys[ident]
        task_for[j.key] = tasks[ident]
        if tkey in cache.table:
            t_ref[tkey] = cache.table[tkey]
        elif tkey not in ref_jobs:
            ref_jobs[tkey] = {"spec": dataclasses.asdict(spec), "tkey": tkey, "fam": fam, "task": tasks[ident]}
    try:
        if ref_jobs:
            bar = tqdm(
                total=len(ref_jobs), desc="reference T* (NLP, full information)", disable=not progress, leave=False
            )
            for item, status, value in pool.map("reference", list(ref_jobs.values())):
                value = value if status == "ok" else None
                t_ref[item["tkey"]] = value
                caches[item["fam"]].table[item["tkey"]] = value
                bar.update()
            bar.close()
            for cache in caches.values():
                cache.save()
        payloads = [
            {
                "spec": dataclasses.asdict(j.spec),
                "labels": j.labels,
                "key": j.key,
                "controller_identity": resolve_controller(j.spec.controller).identity(),
                "t_ref": t_ref.get(task_of.get(j.key)),
                "task": task_for.get(j.key),
                "video_root": str(video_root or out),
            }
            for j in todo
        ]
        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="episodes", disable=not progress)
        for item, status, value in pool.map("episode", payloads):
            if status == "ok":
                row = value
            elif status == "died":
                row = fault_row(item, f"worker died (exit code {value})")
            elif status == "stuck":  # the controller's own fault, not a lost episode
                spec = item["spec"]
                row = fault_row(
                    item,
                    f"controller {spec['controller']}: a call did not come back {value:.0f} s after its call limit "
                    f"of {spec['call_limit']:g} s (it ignored every interrupt, or it was stuck in C code); its worker "
                    "was stopped",
                )
            else:
                row = fault_row(item, f"worker error: {value}")
            log.append(row)
            bar.update()
        bar.close()
    finally:
        for cache in caches.values():
            cache.save()
    return _rows_of(log, keys)


def _rows_of(log: RowLog, keys: list[str]) -> list[dict]:
    by_key = {r["key"]: r for r in log.rows}
    return [by_key[k] for k in keys if k in by_key]


def comparable(row: dict) -> dict:
    """A row without the fields that measure the machine (:data:`nomj.metrics.TIMING_FIELDS`)."""
    return {k: v for k, v in row.items() if k not in metrics.TIMING_FIELDS and k != "fault_detail"}
