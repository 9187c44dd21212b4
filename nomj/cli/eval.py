"""``nomj eval``: closed-loop evaluations over seeded episodes (``delivery``, ``maze``)."""

from __future__ import annotations

import dataclasses

from nomj.cli.common import (
    CONTROLLER_HELP,
    add_dataclass_args,
    add_sweep_args,
    dataclass_from_args,
    inline_threads,
    int_in,
    interrupted,
    split_controllers,
    sweep_options,
    verdict,
)
from nomj.config import stamped_dir


def _eval_parser(esub, name, help, episodes, what, controllers, controllers_help, out):
    """An ``nomj eval`` subcommand: seeded episodes per controller as a sweep, the spec's flags."""
    from nomj.eval.episode.spec import EpisodeSpec

    p = esub.add_parser(name, help=help)
    p.add_argument(
        "--episodes", type=int_in(1), default=episodes, help=f"seeded {what} per controller (default {episodes})"
    )
    p.add_argument("--controller", dest="controller_list", default=controllers, help=controllers_help)
    p.add_argument("--out", default=None, help=f"output folder (default {out})")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_sweep_args(p)
    add_dataclass_args(p, EpisodeSpec, skip=("controller",))
    p.set_defaults(video=False)
    return p


def add_parser(subparsers) -> None:
    ev = subparsers.add_parser("eval", help="closed-loop evaluations over seeded episodes")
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
    p.add_argument("--threads", type=int_in(1, 512), default=1, help="torch threads (default 1)")
    p.set_defaults(func=cmd_eval_delivery)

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
    p.set_defaults(func=cmd_eval_maze, video=False)


def cmd_eval_delivery(args) -> int:
    from nomj.eval.episode.spec import EpisodeSpec, task_kinds
    from nomj.eval.sweeps.eval_delivery import evaluate, markdown, write

    inline_threads(args, args.threads)
    if args.video:
        from nomj.render import select_gl_backend

        select_gl_backend()
    base = dataclass_from_args(EpisodeSpec, args, skip=("controller",))
    if "delivery" not in task_kinds(base.family):
        raise ValueError(f"family: nomj eval delivery runs the delivery families, not {base.family!r}")
    controllers = split_controllers(args.controller_list, "controller")
    out_dir = stamped_dir(args.out, "eval", "delivery")
    try:
        report = evaluate(
            controllers,
            args.episodes,
            seed=args.seed,
            base=base,
            out_dir=out_dir,
            video=args.video,
            progress=not args.quiet,
            **sweep_options(args),
        )
    except KeyboardInterrupt:
        return interrupted(out_dir)
    write(report, out_dir)
    print(markdown(report))
    print(f"\nwrote {out_dir}/summary.md, episodes.csv, report.json")
    return verdict(args, report["rows"])


def cmd_eval_maze(args) -> int:
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.eval_delivery import write_csv
    from nomj.eval.sweeps.eval_maze import evaluate, markdown
    from nomj.jsonio import write_json

    base = dataclasses.replace(dataclass_from_args(EpisodeSpec, args, skip=("controller",)), video=False)
    from nomj.eval.episode.spec import scenario_of

    if not scenario_of(base).maze:
        raise ValueError(f"family: nomj eval maze runs the maze families (maze5-v3, ...), not {base.family!r}")
    controllers = split_controllers(args.controller_list, "controller")
    for c in controllers:  # names checked before any work
        dataclasses.replace(base, controller=c)
    out_dir = stamped_dir(args.out, "eval", f"maze-{base.family}")
    try:
        report = evaluate(
            controllers, args.episodes, base.seed, base, out_dir, progress=not args.quiet, **sweep_options(args)
        )
    except KeyboardInterrupt:
        return interrupted(out_dir)
    text = markdown(report)
    print(text)
    (out_dir / "summary.md").write_text(text + "\n")
    write_csv(report["rows"], out_dir / "episodes.csv")
    write_json(out_dir / "report.json", report)
    print(f"\nwrote {out_dir}/summary.md, episodes.csv, report.json")
    return verdict(args, report["rows"])
