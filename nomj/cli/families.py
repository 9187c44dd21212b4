"""``nomj families``: the registered problem families, or one family's config."""

from __future__ import annotations

import dataclasses
import json


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("families", help="list the registered problem families")
    p.add_argument(
        "--config",
        dest="family_config",
        metavar="ID",
        default=None,
        help="print the resolved default config of one family, with field docs",
    )
    p.set_defaults(func=cmd_families, config=False)


def cmd_families(args) -> int:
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
