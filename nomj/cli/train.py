"""``nomj train``: train a solution operator."""

from __future__ import annotations

import dataclasses
import json

from nomj.cli.common import add_dataclass_args, dataclass_from_args, key_values, writable_file


def add_parser(subparsers) -> None:
    from nomj.train_config import TrainConfig

    p = subparsers.add_parser("train", help="train a solution operator (self-supervised, paper Algorithm training)")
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
    p.set_defaults(func=cmd_train)


def cmd_train(args) -> int:
    import torch

    from nomj.operators import default_operator
    from nomj.problems import make
    from nomj.training import TrainConfig, train

    problem = make(args.family, **key_values(args.set, "--set"))
    config = dataclass_from_args(TrainConfig, args)
    config.validate()
    lineage = None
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
        parent = {k: meta.get(k) for k in ("family", "step", "weights_sha256", "operator", "train_config")}
        lineage = [{"checkpoint": str(args.init), **parent}] + list(meta.get("lineage", []))
        extra = key_values(args.operator, "--operator")
        grown = {"basis", "hypotheses", "spread"}
        if set(extra) - grown:
            raise ValueError(
                f"operator: with --init the architecture is the checkpoint's; only basis=K (re-head a navigation "
                f"operator onto a spline output) and hypotheses=H [spread=S] (grow it H plans a pass) apply, "
                f"got {', '.join(sorted(set(extra) - grown))}"
            )
        if "spread" in extra and "hypotheses" not in extra:
            raise ValueError("operator: spread=S shifts grown hypotheses; it needs hypotheses=H")
        basis = extra.get("basis")
        if basis:  # re-head a per-step navigation operator onto a spline output (nomj.operators.with_basis)
            from nomj.operators import with_basis

            operator = with_basis(operator, int(basis))
            lineage[0]["re_headed"] = {"basis": int(basis)}
            print(f"re-headed onto {basis} spline coefficients a control (the projection of its plans)")
        hypotheses = extra.get("hypotheses")
        if hypotheses is not None:  # H plans a pass, grown from the parent's one (nomj.operators.with_hypotheses)
            from nomj.operators import with_hypotheses

            spread = extra.get("spread", 0.5)
            operator = with_hypotheses(operator, hypotheses, spread)  # checks both, naming them
            spread = float(spread)
            lineage[0]["re_headed"] = {**lineage[0].get("re_headed", {}), "hypotheses": hypotheses, "spread": spread}
            print(f"grown to {hypotheses} plans a pass (turned off the parent's by multiples of {spread})")
    else:
        operator = default_operator(problem, **key_values(args.operator, "--operator"))
    if args.resume:  # the run continues with the checkpoint's own operator
        from nomj.training import load_checkpoint

        _, operator, meta, _ = load_checkpoint(args.resume, family=problem.family_id)
        asked = dataclasses.asdict(problem.config)
        differ = [
            k
            for k in key_values(args.set, "--set")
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
    writable_file(out, "out")
    n_params = sum(p.numel() for p in operator.parameters())
    print(f"training {type(operator).__name__} ({n_params:,} parameters) on {problem.family_id} -> {out}")
    mirror = None
    if config.mirror:  # the navigation problem's symmetry, as the planner's mirror pass applies it
        from nomj.problems.navigation import NavigationProblem

        if isinstance(problem, NavigationProblem):
            from nomj.controllers.nav import mirror_arrays as mirror
    result = train(problem, config, operator, out=out, resume=args.resume, lineage=lineage, mirror=mirror)
    hist = result["history"]
    print(
        f"done: {result['steps']} steps in {result['wall_s']:.0f} s; held-out value "
        f"{hist[-1]['val_cost']:.4g} (best {result['best_val_cost']:.4g}); checkpoint {out}"
    )
    return 0
