"""The console script, run as a user runs it."""

import subprocess
import sys

from nomj.eval.episode.spec import MAIN_SEED
from nomj.problems import FAMILIES, make


def _nomj(*args):
    return subprocess.run([sys.executable, "-m", "nomj", *args], capture_output=True, text=True, timeout=120)


def test_help_lists_subcommands():
    out = _nomj("--help")
    assert out.returncode == 0 and "families" in out.stdout


def test_families_prints_every_family_with_dimensions():
    out = _nomj("families")
    assert out.returncode == 0, out.stderr
    lines = {
        line.split()[0]: line.split()
        for line in out.stdout.splitlines()
        if len(line.split()) > 2 and line.split()[0] in FAMILIES and line.split()[1].isdigit()
    }
    assert set(lines) == set(FAMILIES)
    for fid, cols in lines.items():
        p = make(fid)
        assert cols[1:5] == [str(p.nx), str(p.nu), str(p.intrinsic_dim), str(p.initial_dim)]
    assert lines["unicycle-v1"][1:3] == ["4", "2"] and lines["bumps2d-v1"][3] == "8"


def test_unknown_family_is_a_clear_error():
    out = _nomj("families", "--config", "segway")
    assert out.returncode == 2
    assert "unknown family 'segway'" in out.stderr and "unicycle-v1" in out.stderr
    assert "Traceback" not in out.stderr


def test_the_main_job_runs_end_to_end(tmp_path):
    """The README's main command (`nomj episode --controller nav-no-mpc`), without its video: the seeded
    delivery episode reaches the goal after seeing a pedestrian and replanning around it."""
    import json

    out = _nomj("episode", "--controller", "nav-no-mpc", "--no-video", "--quiet", "--runs", str(tmp_path))
    assert out.returncode == 0, out.stderr
    (run,) = tmp_path.iterdir()
    metrics = json.loads((run / "metrics.json").read_text())
    config = json.loads((run / "config.json").read_text())
    assert metrics["success"] and metrics["termination"] == "goal"
    assert config["episode"]["seed"] == MAIN_SEED and config["episode"]["controller"] == "nav-no-mpc"
    assert "seen at t =" in out.stdout and "the new plan +" in out.stdout
    assert "the navigation MPC followed" in out.stdout
    steps = (run / "episode.jsonl").read_text().splitlines()
    assert len(steps) > 100 and not (run / "video.mp4").exists()


def test_eval_delivery_at_a_tiny_size(tmp_path):
    import json

    out = _nomj(
        "eval",
        "delivery",
        "--episodes",
        "2",
        "--controller",
        "no-mpc",
        "--workers",
        "0",
        "--seed",
        "9000",
        "--no-video",
        "--out",
        str(tmp_path / "ev"),
    )
    assert out.returncode == 0, out.stderr
    rows = [json.loads(line) for line in (tmp_path / "ev" / "rows.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in rows) == [9000, 9001] and {r["controller"] for r in rows} == {"no-mpc"}
    assert all(r["termination"] in ("goal", "collision", "timeout", "left_arena") for r in rows)
    rate = sum(r["success"] for r in rows) / 2
    assert f"{100 * rate:.0f} %" in out.stdout


def test_the_parser_and_a_sweeps_main_process_never_import_torch():
    """`nomj --help` and a sweep's dispatching process start without torch's ~2 s import."""
    import subprocess
    import sys

    code = (
        "import sys, nomj.cli; nomj.cli.build_parser();"
        "from nomj.eval.episode.spec import EpisodeSpec, sample_task; from nomj.eval.sweeps.runner import Job;"
        "s = EpisodeSpec(seed=1); sample_task(s); Job(s).key;"
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_every_command_has_its_module_and_the_help_lists_them_in_order():
    """nomj.cli is a package: one module a command, named after it (``train-rl``: ``train_rl``), with
    add_parser beside its handler."""
    import argparse
    import importlib

    from nomj.cli import COMMANDS, build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    names = list(sub.choices)
    assert [n.replace("-", "_") for n in names] == [m.__name__.rsplit(".", 1)[1] for m in COMMANDS]
    for name in names:
        module = importlib.import_module(f"nomj.cli.{name.replace('-', '_')}")
        assert callable(module.add_parser) and module in COMMANDS


def test_a_commands_default_folder_is_runs_group_name_time():
    import re
    from pathlib import Path

    from nomj.config import stamped_dir

    assert stamped_dir("given/dir", "stress", "axes") == Path("given/dir")
    assert re.fullmatch(r"runs/stress/easy-\d{8}-\d{6}", stamped_dir(None, "stress", "easy").as_posix())
    assert re.fullmatch(r"runs/eval/maze-maze5-v3-\d{8}-\d{6}", stamped_dir("", "eval", "maze-maze5-v3").as_posix())
    assert re.fullmatch(r"runs/leaderboard/\d{8}-\d{6}", stamped_dir(None, "leaderboard").as_posix())


def test_a_boards_spec_flags_take_the_specs_bounds(capsys):
    """--max-time and --compute-scale of nomj suite run / leaderboard are EpisodeSpec fields: their
    bounds are EpisodeSpec.RANGES, the message names the flag (exit 2)."""
    import pytest

    from nomj.cli import build_parser
    from nomj.eval.episode.spec import EpisodeSpec

    parser = build_parser()
    for flag, field in (("--max-time", "max_time"), ("--compute-scale", "compute_scale")):
        lo, hi = EpisodeSpec.RANGES[field]
        args = parser.parse_args(["suite", "run", "walking-v1", flag, str(hi)])
        assert getattr(args, field) == hi
        for bad in (str(hi * 2), str(lo - 1), "nan"):
            with pytest.raises(SystemExit) as exc:
                parser.parse_args(["suite", "run", "walking-v1", flag, bad])
            assert exc.value.code == 2
            assert f"argument {flag}: must lie in [{lo}, {hi}], got {bad}" in capsys.readouterr().err
