"""``nomj bench``: the benchmarks (speed and quality), one sub-command each."""

from __future__ import annotations

from pathlib import Path

from nomj.cli.common import float_in, int_in, print_and_write


def add_parser(subparsers) -> None:
    bench = subparsers.add_parser("bench", help="benchmarks (speed and quality, ratios measured in one run)")
    bsub = bench.add_subparsers(dest="bench_command", metavar="BENCH")
    bsub.required = True
    p = bsub.add_parser("solve", help="operator vs IPOPT / fatrop / multi-start IPOPT on the same tasks")
    p.add_argument("family", help="family id, e.g. unicycle-v1")
    p.add_argument("--checkpoint", default=None, help="operator checkpoint (default: the shipped one)")
    p.add_argument("--tasks", type=int_in(1), default=100, help="held-out tasks (default: 100)")
    p.add_argument("--seed", type=int_in(0), default=2024, help="seed of the held-out tasks (default: 2024)")
    p.add_argument(
        "--multistart", type=int_in(0, 64), default=8, help="starts of the reference IPOPT (0 = off; default 8)"
    )
    p.add_argument("--solvers", default="ipopt,fatrop", help="NLP solvers, comma separated")
    p.add_argument("--threads", type=int_in(0, 512), default=0, help="torch threads (0 = torch's default)")
    p.add_argument("--out", default=None, help="JSON report path (default runs/bench/solve-FAMILY.json)")
    p.set_defaults(func=cmd_bench_solve)
    p = bsub.add_parser(
        "latency", help="plan latency per family and CPU path, replans NO vs NLP, episodes per second (one JSON)"
    )
    p.add_argument("--tasks", type=int_in(1, 10_000), default=20, help="tasks per family (default 20)")
    p.add_argument("--episodes", type=int_in(1, 1000), default=10, help="NO-MPC episodes for the rate (default 10)")
    p.add_argument("--out", default="runs/bench/latency.json", help="JSON report (default runs/bench/latency.json)")
    p.set_defaults(func=cmd_bench_latency)

    p = bsub.add_parser(
        "nav", help="the navigation operator vs its NLP on views recorded from episodes: J ratio, replan latency"
    )
    p.add_argument("--views", type=int_in(1, 100_000), default=500, help="views from episodes (default 500)")
    p.add_argument(
        "--crowd-tasks", type=int_in(1, 10_000), default=50, help="sampled instances with 12 pedestrians (default 50)"
    )
    p.add_argument("--checkpoint", default=None, help="operator checkpoint (default: the shipped nav-v1)")
    p.add_argument(
        "--solvers", default="ipopt,fatrop,sqp,rti", help="NLP solvers compared on the first 100 views ('' = none)"
    )
    p.add_argument("--out", default="runs/bench/nav.json", help="JSON report (default runs/bench/nav.json)")
    p.set_defaults(func=cmd_bench_nav)

    p = bsub.add_parser("world", help="MuJoCo tracking accuracy, real-time factor, video fps")
    p.add_argument("--plans", type=int_in(1), default=20, help="seeded unicycle plans to replay (default 20)")
    p.add_argument(
        "--planner",
        default="operator",
        choices=["operator", "ipopt"],
        help="who makes the plans (default: the shipped operator)",
    )
    p.add_argument("--out", default="runs/bench/world.json")
    p.set_defaults(func=cmd_bench_world)
    p = bsub.add_parser("crowd", help="the pedestrian models side by side: speed, wall overlaps, goals reached")
    p.add_argument("--tasks", type=int_in(1), default=5, help="seeded crowd-v1 rooms (default 5)")
    p.add_argument("--seconds", type=float_in(1.0, 600.0), default=30.0, help="simulated seconds each (default 30)")
    p.add_argument("--out", default="runs/bench/crowd.json")
    p.set_defaults(func=cmd_bench_crowd)
    p = bsub.add_parser("rollout", help="open-loop mismatch sweep: mujoco.rollout vs a Python mj_step loop")
    p.add_argument("--plans", type=int_in(1), default=1000, help="(plan, physics) pairs (default 1000)")
    p.add_argument("--params", type=int_in(1, 10), default=10, help="physics parameter sets per plan (default 10)")
    p.add_argument("--seed", type=int_in(0), default=7000, help="first task seed (default 7000)")
    p.add_argument("--threads", type=int_in(1, 512), default=2, help="rollout threads (default 2)")
    p.add_argument("--out", default="runs/bench/rollout.json")
    p.set_defaults(func=cmd_bench_rollout)
    p = bsub.add_parser("sweep", help="sweep wall time, parallel efficiency, kill-and-resume (one run)")
    p.add_argument("--episodes", type=int_in(1), default=200)
    p.add_argument("--kill-episodes", type=int_in(3), default=60)
    p.add_argument("--seed", type=int_in(0), default=5000)
    p.add_argument("--out", default="runs/bench/sweep.json")
    p.set_defaults(func=cmd_bench_sweep)
    p = bsub.add_parser("operators", help="delivery operator: the paper's attention form vs the efficient form")
    p.add_argument("--batch", type=int_in(1), default=256)
    p.add_argument("--out", default="runs/bench/operators.json")
    p.set_defaults(func=cmd_bench_operators)


def cmd_bench_solve(args) -> int:
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.eval.bench.solve import bench_solve, format_report, write_report
    from nomj.solvers import SOLVERS
    from nomj.training import load_checkpoint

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


def cmd_bench_latency(args) -> int:
    from nomj.eval.bench.latency import bench_latency, format_latency

    report = bench_latency(n_tasks=args.tasks, episodes=args.episodes)
    return print_and_write(format_latency(report), report, args.out)


def cmd_bench_nav(args) -> int:
    from nomj.eval.bench.nav import bench_nav, format_nav

    solvers = tuple(x.strip() for x in args.solvers.split(",") if x.strip())
    report = bench_nav(args.views, args.crowd_tasks, args.checkpoint, solvers=solvers)
    return print_and_write(format_nav(report), report, args.out)


def cmd_bench_world(args) -> int:
    from nomj.render import select_gl_backend

    select_gl_backend()
    from nomj.eval.bench.world import bench_world, format_world

    report = bench_world(args.plans, planner=args.planner)
    text = format_world(report)
    return print_and_write(text, report, args.out)


def cmd_bench_crowd(args) -> int:
    from nomj.eval.bench.crowd import bench_crowd, format_crowd

    report = bench_crowd(args.tasks, args.seconds)
    return print_and_write(format_crowd(report), report, args.out)


def cmd_bench_rollout(args) -> int:
    import torch

    from nomj.eval.sweeps.rollout import bench_rollout, format_rollout

    torch.set_num_threads(1)
    if args.plans < 1 or args.params < 1 or args.threads < 1:
        raise ValueError("plans/params/threads: must be >= 1")
    report = bench_rollout(args.plans, args.params, seed=args.seed, nthread=args.threads)
    return print_and_write(format_rollout(report), report, args.out)


def cmd_bench_sweep(args) -> int:
    from nomj.eval.bench.sweep import bench_sweep, format_sweep

    report = bench_sweep(args.episodes, args.kill_episodes, args.seed)
    return print_and_write(format_sweep(report), report, args.out)


def cmd_bench_operators(args) -> int:
    from nomj.eval.bench.operators import bench_operators, format_operators

    report = bench_operators(batch=args.batch)
    return print_and_write(format_operators(report), report, args.out)
