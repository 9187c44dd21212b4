"""``nomj bench sweep``: the sweep machinery's bars, measured side by side in one run.

1. A nominal NO-MPC sweep of ``episodes`` seeds (no video) with ``--workers 2`` from an empty
   reference-time cache (wall time including the T* solves), then the same sweep into a new folder
   with the cache filled, then with ``--workers 1``: parallel efficiency ``t1 / (2 t2)`` on the
   cached runs (the episodes alone).
2. Kill and resume: a ``kill_episodes`` sweep through the CLI is interrupted with SIGINT, resumed,
   killed with SIGKILL, resumed to the end; its rows are compared with an uninterrupted sweep
   (same keys, no duplicate, identical rows apart from the timing fields).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _command(out, seeds, workers, cache, seed0):
    """``nomj eval delivery`` (NO-MPC) as a user runs it, with its own cache folder."""
    env = {**os.environ, "NOMJ_CACHE": str(cache)}
    args = ["eval", "delivery", "--controller", "no-mpc", "--episodes", str(seeds), "--seed", str(seed0)]
    return [sys.executable, "-m", "nomj", *args, "--workers", str(workers), "--out", str(out)], env


def _sweep(out, seeds, workers, cache, seed0):
    cmd, env = _command(out, seeds, workers, cache, seed0)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _rows(folder):
    return [json.loads(x) for x in (Path(folder) / "rows.jsonl").read_text().splitlines() if x.strip()]


def _kill_after(out, seeds, cache, seed0, n_rows, sig):
    cmd, env = _command(out, seeds, 2, cache, seed0)
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rows = Path(out) / "rows.jsonl"
    while p.poll() is None:
        if rows.exists() and sum(1 for _ in open(rows)) >= n_rows:
            p.send_signal(sig)
            break
        time.sleep(0.05)
    p.wait(60)
    return len(_rows(out)) if rows.exists() else 0


def bench_sweep(episodes: int = 200, kill_episodes: int = 60, seed: int = 5000) -> dict:

    import shutil

    tmp = Path(tempfile.mkdtemp(prefix="nomj-bench-sweep-"))
    try:
        return _bench(tmp, episodes, kill_episodes, seed)
    finally:  # the sweeps' folders are scratch: nothing is left in $TMPDIR
        shutil.rmtree(tmp, ignore_errors=True)


def _bench(tmp: Path, episodes: int, kill_episodes: int, seed: int) -> dict:
    from nomj.eval.sweeps.runner import comparable

    cache = tmp / "cache"
    out = {"episodes": episodes, "seed": seed}
    out["cold_workers2_s"] = _sweep(tmp / "cold", episodes, 2, cache, seed)
    out["cached_workers2_s"] = _sweep(tmp / "warm2", episodes, 2, cache, seed)
    out["cached_workers1_s"] = _sweep(tmp / "warm1", episodes, 1, cache, seed)
    out["parallel_efficiency"] = out["cached_workers1_s"] / (2 * out["cached_workers2_s"])
    rows2, rows1 = _rows(tmp / "warm2"), _rows(tmp / "warm1")
    # the rate end to end (the command as a user runs it) and the workers' own: their episodes' wall
    # time over the 2 workers; the difference is the command's start and end (interpreter, the
    # workers' imports and first planner load: numba's cached kernels ~1 s, the checkpoints; measured)
    busy = sum(r["wall_time_s"] for r in rows2) / 2
    out["cached_workers2_episodes_per_s"] = episodes / out["cached_workers2_s"]
    out["cached_workers2_episode_rate_in_workers"] = episodes / busy
    out["cached_workers2_start_and_end_s"] = out["cached_workers2_s"] - busy
    comp2, comp1 = [comparable(r) for r in rows2], [comparable(r) for r in rows1]
    same = comp2 == comp1
    out["rows_identical_workers1_vs_2"] = sorted(map(json.dumps, comp2)) == sorted(map(json.dumps, comp1))
    out["rows_in_same_order"] = same
    # kill and resume (the first kill_episodes seeds, whose T* are cached)
    ref = tmp / "uninterrupted"
    _sweep(ref, kill_episodes, 2, cache, seed)
    k = tmp / "killed"
    out["rows_after_sigint"] = _kill_after(k, kill_episodes, cache, seed, kill_episodes // 3, signal.SIGINT)
    out["rows_after_sigkill"] = _kill_after(k, kill_episodes, cache, seed, 2 * kill_episodes // 3, signal.SIGKILL)
    _sweep(k, kill_episodes, 2, cache, seed)
    a, b = _rows(ref), _rows(k)
    out["killed_rows"] = len(b)
    out["killed_duplicates"] = len(b) - len({r["key"] for r in b})
    out["killed_equals_uninterrupted"] = sorted(map(json.dumps, map(comparable, a))) == sorted(
        map(json.dumps, map(comparable, b))
    )
    return out


def format_sweep(r: dict) -> str:
    return "\n".join(
        [
            f"nomj bench sweep: NO-MPC, nominal physics, no video, seeds {r['seed']}..{r['seed'] + r['episodes'] - 1}",
            f"  {r['episodes']} episodes, --workers 2, empty T* cache: {r['cold_workers2_s']:.1f} s",
            f"  {r['episodes']} episodes, --workers 2, cached T*:     {r['cached_workers2_s']:.1f} s = "
            f"{r['cached_workers2_episodes_per_s']:.1f} episodes/s end to end; in the workers "
            f"{r['cached_workers2_episode_rate_in_workers']:.1f} episodes/s (the rows' wall time over 2 workers; "
            f"{r['cached_workers2_start_and_end_s']:.1f} s of the command is its start and end)",
            f"  {r['episodes']} episodes, --workers 1, cached T*:     {r['cached_workers1_s']:.1f} s",
            f"  parallel efficiency t1 / (2 t2): {100 * r['parallel_efficiency']:.0f} %; rows identical for 1 and 2 "
            f"workers: {r['rows_identical_workers1_vs_2']}",
            f"  kill and resume ({r['rows_after_sigint']} rows kept after SIGINT, {r['rows_after_sigkill']} after "
            f"SIGKILL): {r['killed_rows']} rows, {r['killed_duplicates']} duplicates, identical to an uninterrupted "
            f"sweep: {r['killed_equals_uninterrupted']}",
        ]
    )
