"""The refactor oracle: rows of a fixed set of suite boards, produced from two trees, compared.

A refactor must not change what nomj measures. This script runs the same boards — every shipped
controller on every suite, 10 seeds each (the NLP controllers 2), the selection split — from a
git commit (or a working tree), each in its own non-editable install and its own working folder
(so neither shares the other's T* cache), and prints every row field that differs, identity,
timing and wall-clock fields aside::

    python tools/rows_oracle.py commits cc5ccd9 HEAD          # run both, compare
    python tools/rows_oracle.py run --tree . --out /tmp/rows-new
    python tools/rows_oracle.py compare /tmp/rows-old /tmp/rows-new

Exit status 0 when every row is equal, 1 when any differs or is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

FAST = "open-loop,no-mpc,route-pursuit,dwa,mppi"
NLP = "no-mpc+nlp,nlp-mpc"
#: fields that name or time a row rather than measure the episode
IGNORED = {
    "key",
    "controller_identity",
    "run_dir",
    "fault_detail",
    "wall_time_s",
    "real_time_factor",
    "replan_ms_p50",
    "replan_ms_p99",
    "step_ms_p50",
    "step_ms_p99",
    "delay_ms_p50",
    "delay_ms_p99",
}


def _install(tree: Path, site: Path) -> None:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(site),
            str(tree),
        ],
        check=True,
    )


def _suites(env: dict, cwd: Path) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-m", "nomj", "suite", "list"], env=env, cwd=cwd, check=True, capture_output=True, text=True
    ).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def run(tree: Path, out: Path, episodes: int, nlp_episodes: int, workers: int, groups=("fast", "nlp")) -> None:
    """Install ``tree`` into a private folder and run the oracle's boards into ``out``."""
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="nomj-oracle-"))
    site = work / "site"
    _install(tree.resolve(), site)
    env = {**os.environ, "PYTHONPATH": str(site), "NOMJ_CACHE": str(work / "cache")}
    for suite in _suites(env, work):
        for tag, controllers, n in (("fast", FAST, episodes), ("nlp", NLP, nlp_episodes)):
            if tag not in groups:
                continue
            cmd = [sys.executable, "-m", "nomj", "suite", "run", suite, "--controllers", controllers,
                   "--episodes", str(n), "--split", "selection", "--workers", str(workers), "--quiet",
                   "--out", str(out / f"{suite}-{tag}")]  # fmt: skip
            print("+", " ".join(cmd[1:]), flush=True)
            subprocess.run(cmd, env=env, cwd=work, check=False)


def _rows(folder: Path) -> dict[tuple, dict]:
    rows = {}
    for path in sorted(folder.glob("*/rows.jsonl")):
        for line in path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                rows[(path.parent.name, r["controller"], r["seed"])] = r
    return rows


def compare(a: Path, b: Path, present_only: bool = False) -> int:
    """Print every differing field of the rows of two oracle folders; the number of differences
    (``present_only``: boards run on one side only are listed, not counted)."""
    ra, rb = _rows(a), _rows(b)
    if present_only:
        both = {k[0] for k in ra} & {k[0] for k in rb}
        for side, rows in (("A", ra), ("B", rb)):
            skipped = sorted({k[0] for k in rows} - both)
            if skipped:
                print(f"boards only in {side} (not compared): {', '.join(skipped)}")
        ra = {k: v for k, v in ra.items() if k[0] in both}
        rb = {k: v for k, v in rb.items() if k[0] in both}
    diffs = 0
    for k in sorted(set(ra) | set(rb), key=str):
        if k not in ra or k not in rb:
            print(f"{k}: only in {'B' if k not in ra else 'A'}")
            diffs += 1
            continue
        fa = {f: v for f, v in ra[k].items() if f not in IGNORED}
        fb = {f: v for f, v in rb[k].items() if f not in IGNORED}
        for f in sorted(set(fa) | set(fb)):
            if fa.get(f, "<absent>") != fb.get(f, "<absent>"):
                print(f"{k} {f}: {fa.get(f, '<absent>')!r} != {fb.get(f, '<absent>')!r}")
                diffs += 1
    print(f"{len(ra)} rows in A, {len(rb)} in B, {diffs} differences")
    return diffs


def _checkout(commit: str) -> Path:
    tree = Path(tempfile.mkdtemp(prefix=f"nomj-{commit[:8]}-"))
    subprocess.run(["git", "worktree", "add", "--detach", str(tree), commit], check=True, capture_output=True)
    return tree


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("run", "commits"):
        s = sub.add_parser(name)
        if name == "run":
            g = s.add_mutually_exclusive_group(required=True)
            g.add_argument("--tree", type=Path, help="a working tree (uncommitted changes included)")
            g.add_argument("--commit", help="a git commit of this repository")
            s.add_argument("--out", type=Path, required=True)
        else:
            s.add_argument("old")
            s.add_argument("new", help="a commit, or . for the working tree")
            s.add_argument("--out", type=Path, default=Path("runs") / "oracle")
        s.add_argument("--episodes", type=int, default=10)
        s.add_argument("--nlp-episodes", type=int, default=2)
        s.add_argument("--workers", type=int, default=2)
        s.add_argument("--groups", default="fast,nlp", help="fast (5 controllers), nlp (the NLP controllers), or both")
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--present-only", action="store_true", help="compare the boards both folders hold")
    args = p.parse_args(argv)
    if args.cmd == "compare":
        return int(compare(args.a, args.b, args.present_only) > 0)
    if args.cmd == "run":
        tree = args.tree or _checkout(args.commit)
        run(tree, args.out, args.episodes, args.nlp_episodes, args.workers, args.groups.split(","))
        return 0
    outs = []
    for rev in (args.old, args.new):
        out = args.out / rev.replace("/", "_").replace(".", "tree")
        run(
            Path(".") if rev == "." else _checkout(rev),
            out,
            args.episodes,
            args.nlp_episodes,
            args.workers,
            args.groups.split(","),
        )
        outs.append(out)
    return int(compare(*outs) > 0)


if __name__ == "__main__":
    sys.exit(main())
