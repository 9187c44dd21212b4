"""``nomj bench operators``: the delivery operator's paper form against its efficient form.

Appendix D runs the 2-layer Transformer over ``[time query, obstacles]`` once per time query
(``attention="paper"``: N sequences per task). nomj's efficient form encodes the obstacles once
and lets all N queries cross-attend in one batched call (``attention="cross"``). Timing is of
the network forward (weights do not change the cost), on the same delivery tasks, same run.
"""

from __future__ import annotations

import time

import numpy as np
import torch


def _time(fn, repeats: int) -> float:
    fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return float(np.median(samples))


def bench_operators(threads=(1, 2), batch: int = 256, repeats: int = 50, seed: int = 0) -> dict:
    from nomj.operators import default_operator, featurize
    from nomj.problems import make

    problem = make("delivery-robot-v2")
    tasks = problem.sample_tasks(batch, seed)
    out = {"family": problem.family_id, "n_steps": problem.n_steps, "batch": batch, "rows": []}
    env1 = problem.tensors(tasks[:1])
    envb = problem.tensors(tasks)
    feats1, featsb = featurize(problem, env1), featurize(problem, envb)
    for n_threads in threads:
        torch.set_num_threads(n_threads)
        for form in ("paper", "cross"):
            torch.manual_seed(0)
            op = default_operator(problem, architecture="attention", attention=form).eval()
            with torch.inference_mode():
                t1 = _time(lambda op=op: op(*feats1), repeats)
                tb = _time(lambda op=op: op(*featsb), max(5, repeats // 10))
            out["rows"].append(
                {
                    "form": form,
                    "threads": n_threads,
                    "batch1_ms": t1 * 1e3,
                    "per_task_ms_at_batch": tb / batch * 1e3,
                    "params": sum(p.numel() for p in op.parameters()),
                }
            )
    return out


def format_operators(r: dict) -> str:
    lines = [
        f"nomj bench operators: delivery operator, N = {r['n_steps']} time queries, batch {r['batch']}",
        "",
        "| form | threads | batch-1 forward ms | per task ms at batch | parameters |",
        "|---|---|---|---|---|",
    ]
    for row in r["rows"]:
        lines.append(
            f"| {row['form']} | {row['threads']} | {row['batch1_ms']:.3f} | {row['per_task_ms_at_batch']:.4f} | "
            f"{row['params']:,} |"
        )
    by = {(row["form"], row["threads"]): row for row in r["rows"]}
    for n in sorted({row["threads"] for row in r["rows"]}):
        p, c = by[("paper", n)], by[("cross", n)]
        lines.append(
            f"threads {n}: cross is {p['batch1_ms'] / c['batch1_ms']:.1f}x faster at batch 1, "
            f"{p['per_task_ms_at_batch'] / c['per_task_ms_at_batch']:.1f}x per task at batch {r['batch']}"
        )
    return "\n".join(lines)
