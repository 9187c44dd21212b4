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
    """The README's main command (`nomj episode`), without its video: the seeded delivery episode
    reaches the goal after seeing a pedestrian and replanning around it."""
    import json

    out = _nomj("episode", "--no-video", "--quiet", "--runs", str(tmp_path))
    assert out.returncode == 0, out.stderr
    (run,) = tmp_path.iterdir()
    metrics = json.loads((run / "metrics.json").read_text())
    config = json.loads((run / "config.json").read_text())
    assert metrics["success"] and metrics["termination"] == "goal"
    assert config["episode"]["seed"] == MAIN_SEED and config["episode"]["controller"] == "no-mpc"
    assert "seen at t =" in out.stdout and "the new plan +" in out.stdout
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
        "from nomj.eval.episode.runner import EpisodeSpec, sample_task; from nomj.eval.sweeps.runner import Job;"
        "s = EpisodeSpec(seed=1); sample_task(s); Job(s).key;"
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
