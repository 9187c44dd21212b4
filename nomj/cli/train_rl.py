"""``nomj train-rl``: train the field's learned row, a PPO policy (stable-baselines3), on nomj's env."""

from __future__ import annotations

import shlex
import sys

from nomj.cli.common import add_dataclass_args, dataclass_from_args, writable_file


def add_parser(subparsers) -> None:
    from nomj.train_config import RLConfig

    p = subparsers.add_parser(
        "train-rl",
        help="train a PPO policy (stable-baselines3) on nomj/Delivery-v4's robot-frame wrapper (train seeds only)",
        description=(
            "Train PPO on nomj.rl.RobotFrameEnv: the suites static-v1, walking-v1, crowd-v1, office-v1 and "
            "stress-medium-v1 drawn uniformly, their train-split seeds (0-3999), the robot-frame observation and "
            "the shaped reward of nomj.rl. Writes OUT (the SB3 .zip), OUT.json (command, config, steps, wall "
            "time, lineage, hash) and checkpoints under OUT's stem + .checkpoints/; prints the controller "
            "reference that runs it (nomj.controllers.ppo:PPO(policy=..., sha256=...))."
        ),
    )
    p.add_argument("--out", default="runs/rl/ppo.zip", help="the policy file, .zip (default runs/rl/ppo.zip)")
    add_dataclass_args(p, RLConfig)
    p.set_defaults(func=cmd_train_rl)


def cmd_train_rl(args) -> int:
    from nomj.rl import train
    from nomj.train_config import RLConfig

    config = dataclass_from_args(RLConfig, args)
    config.validate()
    out = writable_file(args.out, "out", suffixes=(".zip",))
    command = "nomj " + shlex.join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("nomj") else ""
    print(f"training PPO for {config.steps:,} decisions with {config.workers} worker(s) -> {out}")
    meta = train(config, out, command=command)
    print(
        f"done: {meta['steps']:,} decisions, {meta['episodes']} episodes in {meta['wall_time_s']:.0f} s; "
        f"training episodes' success (last 500) {meta['train_success_last_500']}; policy {out}\n"
        f"run it: nomj suite run static-v1 --split selection --controllers "
        f"\"nomj.controllers.ppo:PPO(policy='{out}', sha256='{meta['sha256'][:16]}')\""
    )
    return 0
