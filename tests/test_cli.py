"""The console script, run as a user runs it."""

import subprocess
import sys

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
