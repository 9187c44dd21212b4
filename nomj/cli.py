"""The ``nomj`` command line: small subcommands, each a thin layer over the library."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path


def _int_in(lo: int, hi: int | None = None):
    """An argparse type: an integer in [lo, hi] (argparse names the flag; exit 2)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must lie in [{lo}, {hi if hi is not None else 'inf'}], got {v}")
        return v

    return parse


def _float_in(lo: float, hi: float):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not (lo <= v <= hi):  # NaN fails too
            raise argparse.ArgumentTypeError(f"must lie in [{lo}, {hi}], got {text}")
        return v

    return parse


def _cmd_families(args) -> int:
    from nomj.problems import FAMILIES, config_help, make

    if args.config:
        problem = make(args.family_config)
        cfg = dataclasses.asdict(problem.config)
        helps = config_help(problem.config)
        print(f"{problem.family_id}: {FAMILIES[problem.family_id].summary}")
        for name, value in cfg.items():
            print(f"  {name:20s} = {json.dumps(value):28s} {helps.get(name, '')}")
        return 0
    header = f"{'id':20s} {'nx':>3s} {'nu':>3s} {'k':>4s} {'d':>3s} {'N_t':>4s} {'T':>6s}  tags / summary"
    print(header)
    print("-" * len(header))
    for fid, spec in FAMILIES.items():
        p = make(fid)
        horizon = "free" if p.free_time else f"{p.config.horizon:g}"
        print(
            f"{fid:20s} {p.nx:3d} {p.nu:3d} {p.intrinsic_dim:4d} {p.initial_dim:3d} {p.n_steps:4d} {horizon:>6s}  "
            f"{','.join(spec.tags)}"
        )
        print(f"{'':20s} {'':3s} {'':3s} {'':4s} {'':3s} {'':4s} {'':6s}  {spec.summary}")
    print(
        "\nnx, nu: state and control dimensions; k: intrinsic dimension of the environment B "
        "(paper §2.1, e.g. (D+2)·N_b);\nd: sampled scalars of the initial/target state; T: horizon ('free' = decision variable)."
    )
    print("Show a family's config with: nomj families --config ID")
    return 0


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _key_values(pairs, what: str) -> dict:
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ValueError(f"{what}: expected KEY=VALUE, got {pair!r}")
        k, v = pair.split("=", 1)
        v = _parse_value(v)
        out[k] = tuple(v) if isinstance(v, list) else v
    return out


def _nested(f) -> type | None:
    """The dataclass type of a field whose default is a dataclass instance (e.g. ``physics``)."""
    factory = f.default_factory
    return factory if factory is not dataclasses.MISSING and dataclasses.is_dataclass(factory) else None


def add_dataclass_args(parser, cls, prefix: str = "", skip=(), dest_prefix: str = ""):
    """One ``--field`` option per dataclass field, help text from the field's metadata; a field
    holding a dataclass (``EpisodeSpec.physics``) becomes an argument group of its own fields."""
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        sub = _nested(f)
        if sub is not None:
            group = parser.add_argument_group(f"{f.name} ({f.metadata.get('help', '')})")
            add_dataclass_args(group, sub, prefix, dest_prefix=f"{dest_prefix}{f.name}.")
            continue
        default = f.default
        flag = "--" + prefix + f.name.replace("_", "-")
        dest = dest_prefix + f.name
        if isinstance(default, bool):
            parser.add_argument(
                flag, dest=dest, action=argparse.BooleanOptionalAction, default=default, help=f.metadata.get("help", "")
            )
        else:
            kind = type(default) if default is not None else str
            parser.add_argument(
                flag,
                dest=dest,
                type=kind,
                default=default,
                metavar=f.name.upper(),
                help=f"{f.metadata.get('help', '')} (default: {default})".strip(),
            )


def _writable_dir(path, field: str) -> Path:
    """Check, before any work, that ``path`` is (or can be made) a folder this process can write."""
    path = Path(path)
    probe = path
    while not probe.exists():  # the nearest existing ancestor decides
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{field}: {str(probe)!r} is a file, not a folder (in {str(path)!r})")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{field}: cannot write to {str(probe)!r} (permission denied)")
    return path


def _writable_file(path, field: str, suffixes=None) -> Path:
    """Check, before any work, that the file ``path`` can be written (its folder: :func:`_writable_dir`)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{field}: {str(path)!r} is a folder; give a file name")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{field}: {str(path)!r} must end in {' or '.join(suffixes)}")
    _writable_dir(path.parent, field)
    return path


def _dataclass_from_args(cls, args, skip=(), dest_prefix: str = ""):
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        sub = _nested(f)
        values[f.name] = (
            _dataclass_from_args(sub, args, dest_prefix=f"{dest_prefix}{f.name}.")
            if sub
            else getattr(args, dest_prefix + f.name)
        )
    return cls(**values)


def _cmd_train(args) -> int:
    import torch

    from nomj.operators import default_operator
    from nomj.problems import make
    from nomj.training import TrainConfig, train

    problem = make(args.family, **_key_values(args.set, "--set"))
    config = _dataclass_from_args(TrainConfig, args)
    config.validate()
    if args.init:  # fine-tune: the architecture and weights of another checkpoint, this family's problem
        from nomj.training import load_checkpoint

        _, operator, meta, _ = load_checkpoint(args.init)
        from nomj.operators import feature_dims, widen_tokens

        token_dim = feature_dims(problem)[0]
        have = operator.spec()["kwargs"].get("token_dim")
        if have is not None and token_dim > have and hasattr(problem, "TOKEN_INSERT"):
            operator = widen_tokens(operator, token_dim, problem.TOKEN_INSERT)
            print(
                f"widened the operator's tokens {have} -> {token_dim} (new features at {problem.TOKEN_INSERT}, zero weights)"
            )
        try:  # the operator must fit this family's tasks (dimensions, bump and wall slots)
            with torch.no_grad():
                operator.plan(problem, problem.tensors(problem.sample_tasks(2, seed=0)))
        except Exception as exc:  # noqa: BLE001
            raise ValueError(
                f"init: the operator of {args.init} ({meta['family']}) does not fit {problem.family_id} "
                f"tasks: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            ) from exc
        print(f"initialized from {args.init} ({meta['family']}, step {meta['step']})")
    else:
        operator = default_operator(problem, **_key_values(args.operator, "--operator"))
    if args.resume:  # the run continues with the checkpoint's own operator
        from nomj.training import load_checkpoint

        _, operator, meta, _ = load_checkpoint(args.resume, family=problem.family_id)
        asked = dataclasses.asdict(problem.config)
        differ = [
            k
            for k in _key_values(args.set, "--set")
            if json.dumps(meta["problem_config"].get(k), default=str) != json.dumps(asked[k], default=str)
        ]
        if differ:
            raise ValueError(
                "set: the resumed run was trained with "
                + ", ".join(f"{k}={meta['problem_config'].get(k)!r}" for k in differ)
                + "; a resume continues its own config "
                "(drop --set, or start a new run with --init)"
            )
        print(f"resuming {args.resume} ({meta['family']}, step {meta['step']})")
    out = args.out or f"runs/train/{problem.family_id}/model.pt"
    _writable_file(out, "out")
    n_params = sum(p.numel() for p in operator.parameters())
    print(f"training {type(operator).__name__} ({n_params:,} parameters) on {problem.family_id} -> {out}")
    result = train(problem, config, operator, out=out, resume=args.resume)
    hist = result["history"]
    print(
        f"done: {result['steps']} steps in {result['wall_s']:.0f} s; held-out mean cost "
        f"{hist[-1]['val_cost']:.4g} (best {result['best_val_cost']:.4g}); checkpoint {out}"
    )
    return 0


def _cmd_dataset(args) -> int:
    from nomj.dataset import solve_dataset
    from nomj.problems import make

    problem = make(args.family, **_key_values(args.set, "--set"))
    out = args.out or f"runs/data/{problem.family_id}.npz"
    path = solve_dataset(
        problem, args.n, out, seed=args.seed, multistart=args.multistart, workers=args.workers, progress=args.progress
    )
    print(f"wrote {path}")
    return 0


def _cmd_bench_solve(args) -> int:
    from nomj.eval.bench.solve import bench_solve, format_report, write_report
    from nomj.solvers import SOLVERS
    from nomj.training import load_checkpoint, shipped_checkpoint

    bad = [s for s in args.solvers.split(",") if s not in SOLVERS]
    if bad:
        raise ValueError(f"solvers: unknown solver {', '.join(bad)}; valid: {', '.join(SOLVERS)}")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    ckpt = args.checkpoint or shipped_checkpoint(args.family)
    problem, operator, meta, _ = load_checkpoint(ckpt, family=args.family)
    report = bench_solve(
        problem,
        operator,
        n_tasks=args.tasks,
        seed=args.seed,
        multistart=args.multistart,
        solvers=tuple(args.solvers.split(",")),
    )
    report["checkpoint"] = str(ckpt)
    text = format_report(report)
    print(text)
    out = Path(args.out or f"runs/bench/solve-{problem.family_id}.json")
    write_report(report, out)
    out.with_suffix(".md").write_text(text + "\n")
    print(f"\nwrote {out} and {out.with_suffix('.md')}")
    return 0


def _cmd_episode(args) -> int:
    import torch

    from nomj.eval.episode.runner import EpisodeSpec, run, summary

    torch.set_num_threads(args.threads)
    spec = _dataclass_from_args(EpisodeSpec, args)
    spec.validate()
    _writable_dir(args.runs, "runs")
    if spec.video:  # choose the GL backend before anything imports mujoco's GL layer
        from nomj.render import select_gl_backend

        select_gl_backend()
    print(summary(run(spec, out_root=args.runs, progress=not args.quiet)))
    return 0


def _cmd_render(args) -> int:
    if args.out:  # before any frame is rendered
        _writable_file(args.out, "out", suffixes=(".mp4", ".gif"))
    from nomj.render import select_gl_backend

    select_gl_backend()
    from nomj.eval.episode.runner import rerender

    info = rerender(
        args.run_dir,
        out=args.out,
        fps=args.fps,
        speed=args.speed,
        width=args.width,
        height=args.height,
        camera=args.camera,
    )
    print(
        f"wrote {info['path']}: {info['frames']} frames, rendered at {info['render_fps']:.1f} fps "
        f"via MUJOCO_GL={info['backend']}"
    )
    return 0


def _cmd_bench_world(args) -> int:
    from nomj.render import select_gl_backend

    select_gl_backend()
    from nomj.eval.bench.world import bench_world, format_world

    report = bench_world(args.plans, planner=args.planner)
    text = format_world(report)
    return _print_and_write(text, report, args.out)


def _cmd_bench_crowd(args) -> int:
    from nomj.eval.bench.crowd import bench_crowd, format_crowd

    report = bench_crowd(args.tasks, args.seconds)
    return _print_and_write(format_crowd(report), report, args.out)


def _inline_threads(args, n: int) -> None:
    """torch's threads for episodes run in this process (``--workers 0``); a pool's workers set their
    own, and a main process that only dispatches never imports torch (~2 s sooner to its first row)."""
    if getattr(args, "workers", 1) == 0:
        import torch

        torch.set_num_threads(n)


def _cmd_eval_delivery(args) -> int:
    from nomj.eval.episode.runner import EpisodeSpec, task_kinds
    from nomj.eval.sweeps.eval_delivery import default_out_dir, evaluate, markdown, write

    _inline_threads(args, args.threads)
    if args.video:
        from nomj.render import select_gl_backend

        select_gl_backend()
    base = _dataclass_from_args(EpisodeSpec, args, skip=("controller",))
    if "delivery" not in task_kinds(base.family):
        raise ValueError(f"family: nomj eval delivery runs the delivery families, not {base.family!r}")
    controllers = split_controllers(args.controller_list, "controller")
    out_dir = Path(args.out) if args.out else default_out_dir()
    try:
        report = evaluate(
            controllers,
            args.episodes,
            seed=args.seed,
            base=base,
            out_dir=out_dir,
            video=args.video,
            progress=not args.quiet,
            **_sweep_options(args),
        )
    except KeyboardInterrupt:
        return _interrupted(out_dir)
    write(report, out_dir)
    print(markdown(report))
    print(f"\nwrote {out_dir}/summary.md, episodes.csv, report.json")
    return _verdict(args, report["rows"])


_STRESS_SKIP = ("controller", "video", "fps", "speed", "width", "height", "camera")


def _cmd_stress(args) -> int:
    import datetime as _dt

    from nomj.eval.episode.runner import EpisodeSpec
    from nomj.eval.sweeps.runner import run_sweep
    from nomj.eval.sweeps.stress import PRESETS, axes_table, parse_axes, stress_jobs

    if args.videos and args.report:
        from nomj.render import select_gl_backend

        select_gl_backend()
    if args.list:
        print(axes_table())
        print(f"\npresets: {', '.join(PRESETS)} = every axis at its easy / medium / hard level")
        return 0
    _inline_threads(args, 1)
    # everything is validated before any work starts: names, values, the folder
    base = dataclasses.replace(_dataclass_from_args(EpisodeSpec, args, skip=_STRESS_SKIP), video=False)
    controllers = split_controllers(args.controllers)
    if args.preset and args.preset not in PRESETS:
        raise ValueError(f"preset: must be one of {', '.join(PRESETS)}, got {args.preset!r}")
    axes = parse_axes(args.axes)
    grid = tuple(a.strip() for a in args.grid.split(",")) if args.grid else None
    if grid is not None and len(grid) != 2:
        raise ValueError(f"grid: two comma-separated axes, got {args.grid!r}")
    if args.episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {args.episodes}")
    if args.videos < 0:
        raise ValueError(f"videos: must be >= 0, got {args.videos}")
    seeds = [base.seed + i for i in range(args.episodes)]
    jobs = stress_jobs(base, controllers, seeds, axes=axes, preset=args.preset, grid=grid)
    name = args.preset or ("grid-" + "-".join(grid) if grid else "axes")
    out_dir = (
        Path(args.out)
        if args.out
        else Path("runs") / "stress" / f"{name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    )
    meta = {
        "command": "stress",
        "argv": "nomj " + " ".join(sys.argv[1:]),
        "preset": args.preset,
        "axes": axes,
        "grid": grid,
        "controllers": controllers,
        "seeds": [seeds[0], seeds[-1]],
        "base": dataclasses.asdict(base),
    }
    print(
        f"nomj stress: {len(jobs)} episodes ({len(controllers)} controllers x {len(jobs) // max(len(controllers), 1) // len(seeds)} "
        f"settings x {len(seeds)} seeds) -> {out_dir}"
    )
    try:
        rows = run_sweep(jobs, out_dir, progress=not args.quiet, meta=meta, **_sweep_options(args))
    except KeyboardInterrupt:
        return _interrupted(out_dir)
    ok = sum(r["success"] for r in rows)
    print(f"{len(rows)} episodes, {ok} reached the goal; rows: {out_dir / 'rows.jsonl'}")
    if args.report:
        from nomj.eval.board.report import build

        info = build(out_dir, videos=args.videos, progress=not args.quiet)
        print(f"wrote {info['markdown']} and {info['html']} ({len(info['figures'])} figures)")
    return _verdict(args, rows)


def _cmd_report(args) -> int:
    if args.videos:  # before anything imports mujoco
        from nomj.render import select_gl_backend

        select_gl_backend()
    from nomj.eval.board.report import build

    if args.videos < 0:
        raise ValueError(f"videos: must be >= 0, got {args.videos}")
    info = build(args.run_dir, videos=args.videos, progress=not args.quiet)
    print(
        f"wrote {info['markdown']} and {info['html']} ({len(info['figures'])} figures"
        + (f", {len(info['videos'])} videos" if info["videos"] else "")
        + ")"
    )
    return 0


def _board_args(p) -> None:
    p.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controllers (default: every one nomj registers): " + CONTROLLER_HELP,
    )
    p.add_argument("--episodes", type=_int_in(1), default=30, help="seeds per (controller, suite) (default 30)")
    p.add_argument(
        "--split",
        choices=("test", "selection", "train"),
        default="test",
        help="which of the suite's seeds (default test: report there; choose settings on selection)",
    )
    p.add_argument("--seed", type=_int_in(0), default=None, help="first seed, inside the split (default: its first)")
    p.add_argument(
        "--max-time", type=_float_in(0.0, 3600.0), default=0.0, help="fixed time limit, s (default: nomj eval's)"
    )
    p.add_argument(
        "--compute",
        choices=("free", "measured", "modelled"),
        default="free",
        help="what thinking costs the robot (default free: the world waits; modelled: the calibrated, "
        "deterministic cost of each call; measured: its wall time)",
    )
    p.add_argument(
        "--compute-scale", type=_float_in(0.01, 1000.0), default=1.0, help="the cost x this (10: an embedded board)"
    )
    p.add_argument(
        "--compute-calibration",
        default="",
        help="modelled: the calibration file (default: the one nomj ships; a user's controller needs its own, "
        "`nomj compute calibrate --controllers REF --out FILE`)",
    )
    p.add_argument("--out", default=None, help="sweep folder (default runs/leaderboard/<time>)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_sweep_args(p)


def _cmd_suite_list(args) -> int:
    from nomj.eval.board.suites import SUITES

    for name, suite in SUITES.items():
        print(f"{name:18s} {suite.digest()[:12]}  {suite.summary}")
    return 0


def _cmd_suite_show(args) -> int:
    from nomj.eval.board.suites import describe, get

    suite = get(args.name)
    if args.json:
        print(json.dumps({**suite.definition(), "digest": suite.digest()}, indent=2))
    else:
        print(describe(suite))
    return 0


def _cmd_leaderboard(args) -> int:
    import datetime as _dt

    from nomj.controllers.registry import names
    from nomj.eval.board.leaderboard import markdown_table, run_board
    from nomj.eval.board.suites import DEFAULT_SUITES, SUITES

    if getattr(args, "list", False):
        for name, suite in SUITES.items():
            print(f"{name:18s} {suite.summary}")
        return 0
    _inline_threads(args, 1)
    controllers = split_controllers(args.controllers) if args.controllers is not None else names()
    if getattr(args, "suite", None):
        scenarios = [args.suite]
    else:  # given empty (--suites ""), the list is empty: run_board refuses it
        text = args.suites if args.suites is not None else ",".join(DEFAULT_SUITES)
        scenarios = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in scenarios if s not in SUITES]
    if unknown:
        raise ValueError(f"suites: unknown {', '.join(unknown)}; valid: {', '.join(SUITES)} (nomj suite list)")
    board = "suite" if getattr(args, "suite", None) else "leaderboard"
    out_dir = Path(args.out) if args.out else Path("runs") / board / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        info = run_board(
            controllers,
            scenarios,
            args.episodes,
            args.seed,
            out_dir,
            max_time=args.max_time,
            argv="nomj " + " ".join(sys.argv[1:]),
            progress=not args.quiet,
            split=args.split,
            compute=args.compute,
            compute_scale=args.compute_scale,
            compute_calibration=args.compute_calibration,
            **_sweep_options(args),
        )
    except KeyboardInterrupt:
        return _interrupted(out_dir)
    print(markdown_table(info["result"], scenarios))
    print(f"wrote {info['markdown']}, {info['html']}, results.json, pareto.png")
    return _verdict(args, faults=info["faults"])


def _cmd_compute_calibrate(args) -> int:
    import torch

    from nomj.compute import SHIPPED_CALIBRATION
    from nomj.eval.board.calibrate import DEFAULT_CONTROLLERS, calibrate, show

    torch.set_num_threads(1)
    controllers = split_controllers(args.controllers) if args.controllers is not None else list(DEFAULT_CONTROLLERS)
    suites = [s.strip() for s in args.suites.split(",") if s.strip()]
    _writable_file(args.out or SHIPPED_CALIBRATION, "out")  # before any episode: their work is not lost
    data = calibrate(
        controllers,
        suites,
        args.episodes,
        args.split,
        args.max_time,
        args.out,
        argv="nomj " + " ".join(sys.argv[1:]),
        progress=not args.quiet,
    )
    print(show(data["path"]))
    return 0


def _cmd_compute_show(args) -> int:
    from nomj.eval.board.calibrate import show

    print(show(args.path))
    return 0


def _cmd_checkpoint(args) -> int:
    from nomj.training import load_checkpoint, stamp_checkpoint

    lineage = None
    if args.lineage:
        lineage = json.loads(Path(args.lineage).read_text())
        if (
            not isinstance(lineage, dict)
            or not isinstance(lineage.get("summary"), str)
            or not isinstance(lineage.get("stages"), list)
        ):
            raise ValueError(f"lineage: {args.lineage} must hold an object with a 'summary' string and a 'stages' list")
    for path in args.paths:
        if args.stamp:
            stamp_checkpoint(path)
        if lineage is not None:
            from nomj.jsonio import write_json

            side = Path(path).with_suffix(Path(path).suffix + ".json")
            write_json(side, {**json.loads(side.read_text()), "lineage": lineage})
        _, _, meta, _ = load_checkpoint(path)
        print(f"{path}: {meta['family']}, weights sha256 {meta['weights_sha256'][:16]}…, verified")
    return 0


def _interrupted(out_dir) -> int:
    rows = out_dir / "rows.jsonl"
    n = sum(1 for _ in open(rows)) if rows.exists() else 0
    print(f"\ninterrupted: {n} finished episodes are in {rows}; run the same command again to resume", file=sys.stderr)
    return 130


def _add_sweep_args(p) -> None:
    import os

    p.add_argument(
        "--workers",
        type=_int_in(0, 512),
        default=os.cpu_count() or 1,
        help="episode processes (default: the number of cores; 0 = in this process)",
    )
    p.add_argument(
        "--backend",
        default="pool",
        choices=["pool", "ray"],
        help="pool: processes of this machine; ray: Ray tasks (pip install 'nomj[ray]')",
    )
    p.add_argument("--address", default=None, help="ray: address of a running cluster (default: start a local one)")
    p.add_argument(
        "--resume",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="skip episodes already in the folder's rows.jsonl (default; --no-resume refuses a "
        "folder that holds a sweep)",
    )


def _print_and_write(text: str, report: dict, out) -> int:
    """A benchmark's table to the terminal, its report to ``out`` (strict JSON)."""
    from nomj.jsonio import write_json

    print(text)
    write_json(Path(out), report)
    print(f"\nwrote {out}")
    return 0


def _cmd_bench_latency(args) -> int:
    from nomj.eval.bench.latency import bench_latency, format_latency

    report = bench_latency(n_tasks=args.tasks, episodes=args.episodes)
    return _print_and_write(format_latency(report), report, args.out)


def _cmd_bench_rollout(args) -> int:
    import torch

    from nomj.eval.sweeps.rollout import bench_rollout, format_rollout

    torch.set_num_threads(1)
    if args.plans < 1 or args.params < 1 or args.threads < 1:
        raise ValueError("plans/params/threads: must be >= 1")
    report = bench_rollout(args.plans, args.params, seed=args.seed, nthread=args.threads)
    return _print_and_write(format_rollout(report), report, args.out)


def _cmd_bench_sweep(args) -> int:
    from nomj.eval.bench.sweep import bench_sweep, format_sweep

    report = bench_sweep(args.episodes, args.kill_episodes, args.seed)
    return _print_and_write(format_sweep(report), report, args.out)


def _cmd_eval_maze(args) -> int:
    import datetime as _dt

    from nomj.eval.episode.runner import EpisodeSpec
    from nomj.eval.sweeps.eval_delivery import write_csv
    from nomj.eval.sweeps.eval_maze import evaluate, markdown
    from nomj.jsonio import write_json

    base = dataclasses.replace(_dataclass_from_args(EpisodeSpec, args, skip=("controller",)), video=False)
    from nomj.eval.episode.spec import is_maze

    if not is_maze(base):
        raise ValueError(f"family: nomj eval maze runs the maze families (maze5-v3, ...), not {base.family!r}")
    controllers = split_controllers(args.controller_list, "controller")
    for c in controllers:  # names checked before any work
        dataclasses.replace(base, controller=c)
    out_dir = (
        Path(args.out)
        if args.out
        else Path("runs") / "eval" / f"maze-{base.family}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    )
    try:
        report = evaluate(
            controllers, args.episodes, base.seed, base, out_dir, progress=not args.quiet, **_sweep_options(args)
        )
    except KeyboardInterrupt:
        return _interrupted(out_dir)
    text = markdown(report)
    print(text)
    (out_dir / "summary.md").write_text(text + "\n")
    write_csv(report["rows"], out_dir / "episodes.csv")
    write_json(out_dir / "report.json", report)
    print(f"\nwrote {out_dir}/summary.md, episodes.csv, report.json")
    return _verdict(args, report["rows"])


def _cmd_reproduce(args) -> int:
    import torch

    from nomj.eval.reproduce.experiments import listing, reproduce

    if args.list or not args.experiment:
        print(listing())
        return 0
    torch.set_num_threads(1)
    if args.out:
        _writable_dir(args.out, "out")
    res = reproduce(args.experiment, out_dir=args.out, full=args.full, n_tasks=args.tasks, steps=args.steps)
    print((res["out"] / "results.md").read_text())
    print(f"wrote {res['out']}/results.md, results.json and {len(res['figures'])} figures")
    return 0


def _cmd_bench_operators(args) -> int:
    from nomj.eval.bench.operators import bench_operators, format_operators

    report = bench_operators(batch=args.batch)
    return _print_and_write(format_operators(report), report, args.out)


def _sweep_options(args) -> dict:
    """The sweep flags of ``_add_sweep_args`` as :func:`nomj.eval.sweeps.runner.run_sweep`'s options."""
    return dict(workers=args.workers, backend=args.backend, address=args.address, resume=args.resume)


#: the controllers a --controller flag takes
CONTROLLER_HELP = (
    "open-loop, no-mpc, no-mpc+nlp, nlp-mpc, route-pursuit, dwa, mppi, a name registered by an installed package (entry-point group "
    "nomj.controllers), or module:attr / path/file.py:attr with parameters as 'module:attr(key=value, ...)' "
    "(docs/controllers.md)"
)


def split_controllers(refs: str, field: str = "controllers") -> list[str]:
    """A comma-separated controller list of a flag (``field``); an empty one (``""``, ``","``) is an error."""
    from nomj.controllers.registry import split

    out = split(refs)
    if not out:
        raise ValueError(f"{field}: empty list; name at least one controller, got {refs!r}")
    return out


def _verdict(args, rows=None, faults=None) -> int:
    """A board's exit status, its rows written: 1 where a controller's every episode ended as a
    fault (a board that measured nothing of it, said on stderr: :func:`nomj.eval.board.report.all_faults`),
    else 0."""
    if faults is None:
        from nomj.eval.board.report import all_faults

        faults = all_faults(rows)
    for line in faults:
        print(f"nomj {args.command}: {line}", file=sys.stderr)
    return 1 if faults else 0


def _eval_parser(esub, name, help, episodes, what, controllers, controllers_help, out):
    """An ``nomj eval`` subcommand: seeded episodes per controller as a sweep, the spec's flags."""
    from nomj.eval.episode.runner import EpisodeSpec

    p = esub.add_parser(name, help=help)
    p.add_argument(
        "--episodes", type=_int_in(1), default=episodes, help=f"seeded {what} per controller (default {episodes})"
    )
    p.add_argument("--controller", dest="controller_list", default=controllers, help=controllers_help)
    p.add_argument("--out", default=None, help=f"output folder (default {out})")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_sweep_args(p)
    add_dataclass_args(p, EpisodeSpec, skip=("controller",))
    p.set_defaults(video=False)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nomj", description="nomj: learned solution operators for optimal control, executed in MuJoCo."
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors too")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("families", help="list the registered problem families")
    p.add_argument(
        "--config",
        dest="family_config",
        metavar="ID",
        default=None,
        help="print the resolved default config of one family, with field docs",
    )
    p.set_defaults(func=_cmd_families, config=False)

    from nomj.train_config import TrainConfig

    p = sub.add_parser("train", help="train a solution operator (self-supervised, paper Algorithm training)")
    p.add_argument("family", help="family id, e.g. unicycle-v1 (see `nomj families`)")
    p.add_argument("--out", default=None, help="checkpoint path (default runs/train/FAMILY/model.pt)")
    p.add_argument("--resume", default=None, help="continue from a <checkpoint>.last file")
    p.add_argument("--init", default=None, help="start from the weights (and architecture) of a checkpoint")
    p.add_argument(
        "--set", nargs="*", action="extend", metavar="KEY=VALUE", help="override problem config fields (repeatable)"
    )
    p.add_argument(
        "--operator",
        nargs="*",
        action="extend",
        metavar="KEY=VALUE",
        help="override operator constructor arguments (repeatable)",
    )
    add_dataclass_args(p, TrainConfig)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("dataset", help="solve a family's sampled tasks with multi-start IPOPT (a teacher for train)")
    p.add_argument("family", help="family id (see `nomj families`)")
    p.add_argument("--n", type=_int_in(1), default=2000, help="number of tasks (default 2000)")
    p.add_argument(
        "--seed", type=_int_in(0), default=12345, help="task seed (default 12345, apart from training seeds)"
    )
    p.add_argument("--multistart", type=_int_in(1, 64), default=4, help="IPOPT starts per task, best kept (default 4)")
    p.add_argument("--workers", type=_int_in(1, 512), default=1, help="solver processes (default 1)")
    p.add_argument(
        "--set", nargs="*", action="extend", metavar="KEY=VALUE", help="override problem config fields (repeatable)"
    )
    p.add_argument("--out", default=None, help="output .npz (default runs/data/FAMILY.npz)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="show a progress bar")
    p.set_defaults(func=_cmd_dataset)

    bench = sub.add_parser("bench", help="benchmarks (speed and quality, ratios measured in one run)")
    bsub = bench.add_subparsers(dest="bench_command", metavar="BENCH")
    bsub.required = True
    p = bsub.add_parser("solve", help="operator vs IPOPT / fatrop / multi-start IPOPT on the same tasks")
    p.add_argument("family", help="family id, e.g. unicycle-v1")
    p.add_argument("--checkpoint", default=None, help="operator checkpoint (default: the shipped one)")
    p.add_argument("--tasks", type=_int_in(1), default=100, help="held-out tasks (default: 100)")
    p.add_argument("--seed", type=_int_in(0), default=2024, help="seed of the held-out tasks (default: 2024)")
    p.add_argument(
        "--multistart", type=_int_in(0, 64), default=8, help="starts of the reference IPOPT (0 = off; default 8)"
    )
    p.add_argument("--solvers", default="ipopt,fatrop", help="NLP solvers, comma separated")
    p.add_argument("--threads", type=_int_in(0, 512), default=0, help="torch threads (0 = torch's default)")
    p.add_argument("--out", default=None, help="JSON report path (default runs/bench/solve-FAMILY.json)")
    p.set_defaults(func=_cmd_bench_solve)
    p = bsub.add_parser(
        "latency", help="plan latency per family and CPU path, replans NO vs NLP, episodes per second (one JSON)"
    )
    p.add_argument("--tasks", type=_int_in(1, 10_000), default=20, help="tasks per family (default 20)")
    p.add_argument("--episodes", type=_int_in(1, 1000), default=10, help="NO-MPC episodes for the rate (default 10)")
    p.add_argument("--out", default="runs/bench/latency.json", help="JSON report (default runs/bench/latency.json)")
    p.set_defaults(func=_cmd_bench_latency)

    p = bsub.add_parser("world", help="MuJoCo tracking accuracy, real-time factor, video fps")
    p.add_argument("--plans", type=_int_in(1), default=20, help="seeded unicycle plans to replay (default 20)")
    p.add_argument(
        "--planner",
        default="operator",
        choices=["operator", "ipopt"],
        help="who makes the plans (default: the shipped operator)",
    )
    p.add_argument("--out", default="runs/bench/world.json")
    p.set_defaults(func=_cmd_bench_world)
    p = bsub.add_parser("crowd", help="the pedestrian models side by side: speed, wall overlaps, goals reached")
    p.add_argument("--tasks", type=_int_in(1), default=5, help="seeded crowd-v1 rooms (default 5)")
    p.add_argument("--seconds", type=_float_in(1.0, 600.0), default=30.0, help="simulated seconds each (default 30)")
    p.add_argument("--out", default="runs/bench/crowd.json")
    p.set_defaults(func=_cmd_bench_crowd)
    p = bsub.add_parser("rollout", help="open-loop mismatch sweep: mujoco.rollout vs a Python mj_step loop")
    p.add_argument("--plans", type=_int_in(1), default=1000, help="(plan, physics) pairs (default 1000)")
    p.add_argument("--params", type=_int_in(1, 10), default=10, help="physics parameter sets per plan (default 10)")
    p.add_argument("--seed", type=_int_in(0), default=7000, help="first task seed (default 7000)")
    p.add_argument("--threads", type=_int_in(1, 512), default=2, help="rollout threads (default 2)")
    p.add_argument("--out", default="runs/bench/rollout.json")
    p.set_defaults(func=_cmd_bench_rollout)
    p = bsub.add_parser("sweep", help="sweep wall time, parallel efficiency, kill-and-resume (one run)")
    p.add_argument("--episodes", type=_int_in(1), default=200)
    p.add_argument("--kill-episodes", type=_int_in(3), default=60)
    p.add_argument("--seed", type=_int_in(0), default=5000)
    p.add_argument("--out", default="runs/bench/sweep.json")
    p.set_defaults(func=_cmd_bench_sweep)
    p = bsub.add_parser("operators", help="delivery operator: the paper's attention form vs the efficient form")
    p.add_argument("--batch", type=_int_in(1), default=256)
    p.add_argument("--out", default="runs/bench/operators.json")
    p.set_defaults(func=_cmd_bench_operators)

    from nomj.eval.episode.runner import EpisodeSpec

    p = sub.add_parser("episode", help="simulate one episode in MuJoCo, write metrics, records and a video")
    add_dataclass_args(p, EpisodeSpec)
    p.add_argument("--runs", default="runs", help="parent folder of the run directory (default: runs)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_episode)

    p.add_argument(
        "--threads",
        type=_int_in(1, 512),
        default=1,
        help="torch threads (default 1: batch-1 operator inference is fastest single-threaded)",
    )

    ev = sub.add_parser("eval", help="closed-loop evaluations over seeded episodes")
    esub = ev.add_subparsers(dest="eval_command", metavar="EVAL")
    esub.required = True
    p = _eval_parser(
        esub,
        "delivery",
        "controllers on the same seeded delivery tasks: Markdown + CSV",
        100,
        "episodes",
        "no-mpc,nlp-mpc",
        "comma-separated controllers: " + CONTROLLER_HELP,
        "runs/eval/delivery-<time>",
    )
    p.add_argument("--threads", type=_int_in(1, 512), default=1, help="torch threads (default 1)")
    p.set_defaults(func=_cmd_eval_delivery)

    p = sub.add_parser("stress", help="stress-test plans under physics mismatch: a sweep, its rows and a report")
    p.add_argument("--list", action="store_true", help="print the axes, their levels and the presets, then exit")
    p.add_argument(
        "--preset",
        default=None,
        help="easy, medium or hard: each axis alone up to the preset's level, then the presets combined up to it",
    )
    p.add_argument("--axes", default="all", help="comma-separated axes (default: all; see --list)")
    p.add_argument("--grid", default=None, metavar="A,B", help="also every pair of levels of two axes (a heat map)")
    p.add_argument(
        "--controllers",
        default="no-mpc,open-loop",
        help="comma-separated controllers run on the same (task, physics, seed) (default: no-mpc,open-loop; "
        "nlp-mpc takes ~1 min an episode): " + CONTROLLER_HELP,
    )
    p.add_argument("--episodes", type=_int_in(1), default=30, help="seeds per setting, from --seed (default 30)")
    p.add_argument("--out", default=None, help="sweep folder (default runs/stress/<name>-<time>)")
    p.add_argument(
        "--report",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="write report.md/report.html when done (default)",
    )
    p.add_argument("--videos", type=_int_in(0, 1000), default=0, help="render the K worst episodes into the report")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_sweep_args(p)
    add_dataclass_args(p, EpisodeSpec, skip=_STRESS_SKIP)
    for action in p._actions:  # seeds apart from those anything was tuned on (0-15, 1000-1029, 4000-4049)
        if action.dest == "seed":
            action.default, action.help = 7000, "first task seed; seeds SEED..SEED+episodes-1 (default: 7000)"
    p.set_defaults(func=_cmd_stress, video=False)

    from nomj.eval.board.suites import DEFAULT_SUITES

    p = sub.add_parser("leaderboard", help="every controller on the same seeded episodes of the frozen suites, ranked")
    _board_args(p)
    p.add_argument(
        "--suites",
        "--scenarios",
        dest="suites",
        default=None,
        help="comma-separated suites (default: " + ", ".join(DEFAULT_SUITES) + "; every suite: nomj suite list)",
    )
    p.add_argument("--list", action="store_true", help="print the suites, then exit")
    p.set_defaults(func=_cmd_leaderboard)

    p = sub.add_parser("suite", help="the frozen suites: list, show one, run controllers on one")
    suite_sub = p.add_subparsers(dest="suite_command", required=True, metavar="list|show|run")
    q = suite_sub.add_parser("list", help="the suites and what each one is")
    q.set_defaults(func=_cmd_suite_list)
    q = suite_sub.add_parser("show", help="a suite's definition: digest, seed splits, the spec it runs")
    q.add_argument("name")
    q.add_argument("--json", action="store_true", help="the definition as JSON")
    q.set_defaults(func=_cmd_suite_show)
    q = suite_sub.add_parser("run", help="controllers on a suite's seeds (a one-suite leaderboard)")
    q.add_argument("suite")
    _board_args(q)
    q.set_defaults(func=_cmd_leaderboard)

    p = sub.add_parser("compute", help="the calibrated compute models of compute = modelled: fit one, show one")
    csub = p.add_subparsers(dest="compute_command", required=True, metavar="calibrate|show")
    q = csub.add_parser("calibrate", help="time every act call of a few suite episodes and fit each controller's model")
    q.add_argument("--controllers", default=None, help="comma-separated (default: nomj's own): " + CONTROLLER_HELP)
    q.add_argument(
        "--suites", default="walking-v1,crowd-v1", help="comma-separated suites (default walking-v1,crowd-v1)"
    )
    q.add_argument("--episodes", type=_int_in(1), default=2, help="seeds per (controller, suite) (default 2)")
    q.add_argument("--split", choices=("selection", "train", "test"), default="selection", help="(default selection)")
    q.add_argument("--max-time", type=_float_in(1.0, 3600.0), default=30.0, help="simulated s per episode (default 30)")
    q.add_argument(
        "--out", default=None, help="the file (default: the one nomj ships, nomj/data/compute_calibration.json)"
    )
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_cmd_compute_calibrate)
    q = csub.add_parser("show", help="a calibration: its machine, and each controller's model and fit error")
    q.add_argument("path", nargs="?", default=None, help="(default: the shipped calibration)")
    q.set_defaults(func=_cmd_compute_show)

    p = sub.add_parser("report", help="report.md + report.html with figures of a sweep folder (nomj stress / eval)")
    p.add_argument("run_dir")
    p.add_argument("--videos", type=_int_in(0, 1000), default=0, help="render the K worst episodes and link them")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_report)

    p = _eval_parser(
        esub,
        "maze",
        "maze episodes in MuJoCo: open loop and closed loop on the same mazes",
        50,
        "mazes",
        "open-loop,no-mpc",
        "comma-separated: open-loop (plan once), no-mpc (replan from the robot's position), no-mpc+nlp "
        "(with the NLP for plans that cross a wall), or a user's module:attr",
        "runs/eval/maze-FAMILY-<time>",
    )
    for action in p._actions:
        if action.dest == "family":
            action.default, action.help = (
                "maze5-v3",
                "maze family (default maze5-v3: closed maze, start anywhere, the route operator)",
            )
        if action.dest == "seed":
            action.default, action.help = 8000, "first maze seed (default 8000)"
    p.set_defaults(func=_cmd_eval_maze, video=False)

    p = sub.add_parser("reproduce", help="regenerate an experiment of the paper: figures, claims and verdicts")
    p.add_argument("experiment", nargs="?", default=None, help="experiment name (see --list)")
    p.add_argument("--list", action="store_true", help="name the experiments, with their default wall time")
    p.add_argument("--full", action="store_true", help="the paper's sizes (where an experiment has them)")
    p.add_argument("--out", default=None, help="output folder (default runs/reproduce/EXPERIMENT)")
    p.add_argument(
        "--tasks",
        type=_int_in(1, 100_000),
        default=None,
        help="held-out instances per setting (default: the experiment's size)",
    )
    p.add_argument(
        "--steps",
        type=_int_in(1, 10_000_000),
        default=None,
        help="optimizer steps per training (default: the experiment's CPU size; --full: the paper's)",
    )
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("checkpoint", help="verify operator checkpoints (content hashes), or stamp old ones")
    p.add_argument("paths", nargs="+", help="checkpoint files (.pt)")
    p.add_argument(
        "--stamp", action="store_true", help="add the content hashes to checkpoints of an older nomj (weights kept)"
    )
    p.add_argument(
        "--lineage",
        default=None,
        help="a JSON file ({summary, stages: [...]}) written as the checkpoint's lineage in its .json sidecar",
    )
    p.set_defaults(func=_cmd_checkpoint)

    p = sub.add_parser("render", help="re-render a recorded episode (RUN_DIR from `nomj episode`)")
    p.add_argument("run_dir")
    p.add_argument("--out", default=None, help="video path, .mp4 or .gif (default RUN_DIR/video.mp4)")
    p.add_argument("--fps", type=_int_in(1, 120), default=20)
    p.add_argument("--speed", type=_float_in(0.05, 100.0), default=4.0, help="simulated seconds per video second")
    p.add_argument("--width", type=_int_in(16, 4096), default=640)
    p.add_argument("--height", type=_int_in(16, 4096), default=480)
    p.add_argument("--camera", default="top", choices=["top", "chase"])
    p.set_defaults(func=_cmd_render)

    return parser


def main(argv=None) -> int:
    from nomj.render import RenderBackendError, sanitize_mujoco_gl

    sanitize_mujoco_gl()  # before anything imports mujoco: a bad MUJOCO_GL must not break --no-video
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "family_config", None):
        args.config = True
    try:
        return args.func(args)
    except BrokenPipeError:  # `nomj families | head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:  # a command without its own (the sweeps say where their rows are)
        if args.debug:
            raise
        print(f"nomj {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, RenderBackendError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        # bad input, a missing file or a missing system package: one clear message, exit 2; tracebacks
        # are for bugs (and with --debug)
        if args.debug:
            raise
        text = str(exc) if not isinstance(exc, OSError) else f"{exc.strerror or exc}: {exc.filename}"
        print(f"nomj {args.command}: error: {text}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
