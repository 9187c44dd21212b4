"""nomj.fields: one validator for the declared ranges of the scenario dataclasses and of CLI flags.

The bound cases are derived from each class's ``RANGES`` table, so a field declared there is covered."""

import argparse
import ast
import dataclasses
import math
import pickle
from pathlib import Path

import pytest

from nomj.eval.episode.spec import EpisodeSpec
from nomj.fields import Range, check_range, check_ranges, ranged
from nomj.sim.crowd import CrowdParams
from nomj.sim.physics import Disturbances, PhysicsParams
from nomj.train_config import TrainConfig


def _episode(**kw):
    return EpisodeSpec(video=False, **kw)


def _train(**kw):
    TrainConfig(**kw).validate()


#: each validated class and how one is built and checked with a field set
BUILDERS = {
    EpisodeSpec: _episode,
    PhysicsParams: PhysicsParams,
    Disturbances: Disturbances,
    CrowdParams: lambda **kw: CrowdParams(crowd_model="jupedsim", **kw),
    TrainConfig: _train,
}


def _numbers(cls):
    return [f for f in dataclasses.fields(cls) if type(f.default) in (int, float)]


def _cases():
    """(class, field, value, accepted) at and just beyond each declared bound."""
    for cls in BUILDERS:
        integers = {f.name for f in _numbers(cls) if type(f.default) is int}
        for name, bounds in cls.RANGES.items():
            lo, hi = bounds
            lo_open, hi_open = getattr(bounds, "lo_open", False), getattr(bounds, "hi_open", False)
            for b, sign, is_open in ((lo, -1, lo_open), (hi, 1, hi_open)):
                if b is None:
                    continue
                step = 1 if name in integers else max(1e-9, abs(b) * 1e-6)
                yield cls, name, b, not is_open
                yield cls, name, b + sign * step, False
                if not is_open and name not in integers:
                    yield cls, name, b - sign * step, True  # just inside


def _crowd_pair(name, v):  # crowd_min <= crowd_max is a cross-field rule of its own
    if name == "crowd_min" and isinstance(v, int) and v > 4:
        return {"crowd_max": min(v, 12)}
    if name == "crowd_max" and isinstance(v, int) and v < 2:
        return {"crowd_min": max(v, 0)}
    return {}


@pytest.mark.parametrize(("cls", "name", "value", "ok"), list(_cases()), ids=lambda x: getattr(x, "__name__", repr(x)))
def test_each_declared_bound_is_kept(cls, name, value, ok):
    kw = {name: value, **_crowd_pair(name, value)}
    if name == "control_dt" and ok:  # a whole number of physics timesteps, as the spec asks
        kw["physics"] = PhysicsParams(timestep=value / max(1, round(value / 0.005)))
    if ok:
        BUILDERS[cls](**kw)
    else:
        with pytest.raises(ValueError, match=f"^{name}: must"):
            BUILDERS[cls](**kw)


@pytest.mark.parametrize("cls", list(BUILDERS), ids=lambda c: c.__name__)
def test_bools_and_non_finite_numbers_are_refused_naming_the_field(cls):
    for f in _numbers(cls):
        for bad in (True, False, math.nan, math.inf, -math.inf, "1", None):
            with pytest.raises(ValueError, match=f"^{f.name}: must"):
                BUILDERS[cls](**{f.name: bad})
        if type(f.default) is int:
            with pytest.raises(ValueError, match=f"^{f.name}: must be an integer"):
                BUILDERS[cls](**{f.name: float(f.default)})


@pytest.mark.parametrize("cls", [PhysicsParams, Disturbances, CrowdParams, TrainConfig], ids=lambda c: c.__name__)
def test_every_number_has_a_declared_range(cls):
    assert sorted(cls.RANGES) == sorted(f.name for f in _numbers(cls))


def test_an_int_given_to_a_float_field_becomes_a_float():
    assert type(PhysicsParams(mass_scale=2).mass_scale) is float
    assert type(Disturbances(push_force=3).push_force) is float
    assert type(CrowdParams(crowd_speed=1).crowd_speed) is float
    assert type(EpisodeSpec(video=False, sensing_radius=1).sensing_radius) is int  # the spec keeps what it got


def test_check_range():
    assert check_range(0.5, "x", 0.0, 1.0) == 0.5
    assert check_range(3, "n", 1, None, integer=True) == 3
    for v, kw, message in [
        (1.0, {"hi_open": True}, r"^x: must lie in \[0.0, 1.0\), got 1.0$"),
        (0.0, {"lo_open": True}, r"^x: must lie in \(0.0, 1.0\], got 0.0$"),
        (-0.1, {}, r"^x: must lie in \[0.0, 1.0\], got -0.1$"),
        (True, {}, r"^x: must be a number, got True$"),
        ("0.5", {}, r"^x: must be a number, got '0.5'$"),
        (math.nan, {}, r"^x: must lie in \[0.0, 1.0\], got nan$"),
        (2.0, {"integer": True}, r"^x: must be an integer, got 2.0$"),
    ]:
        with pytest.raises(ValueError, match=message):
            check_range(v, "x", 0.0, 1.0, **kw)
    with pytest.raises(ValueError, match=r"^lr: must be > 0.0, got 0.0$"):
        check_range(0.0, "lr", 0.0, None, lo_open=True)
    with pytest.raises(ValueError, match=r"^lr: must be finite, got inf$"):
        check_range(math.inf, "lr", 0.0, None)
    assert check_range(math.inf, "t", 0.0, None, finite=False) == math.inf
    with pytest.raises(ValueError, match="^t: must be finite, got nan"):
        check_range(math.nan, "t", 0.0, None, finite=False)
    assert check_range(2**70, "big", 0, None, integer=True) == 2**70  # an int is finite


def test_check_ranges_checks_the_declared_fields_in_order():
    @dataclasses.dataclass
    class Toy:
        n: int = 3
        p: float = 0.5
        RANGES = {"n": (1, 10), "p": Range(0.0, 1.0, hi_open=True)}

    check_ranges(Toy())
    with pytest.raises(ValueError, match=r"^p: must lie in \[0.0, 1.0\), got 1.0$"):
        check_ranges(Toy(p=1.0))
    with pytest.raises(ValueError, match="^n: must be an integer"):
        check_ranges(Toy(n=3.0, p=2.0))
    with pytest.raises(TypeError, match="no field: q"):
        check_ranges(Toy(), {"q": (0, 1)})


def test_a_range_unpacks_and_pickles_as_declared():
    r = Range(-0.5, 0.5, lo_open=True, hi_open=True)
    lo, hi = r
    assert (lo, hi) == (-0.5, 0.5) and r == (-0.5, 0.5)
    back = pickle.loads(pickle.dumps(r))
    assert back == r and back.lo_open and back.hi_open


def test_the_argparse_type_names_the_flag(capsys):
    lo, hi = EpisodeSpec.RANGES["max_time"]
    parser = argparse.ArgumentParser(prog="p")
    parser.add_argument("--max-time", type=ranged("max_time", lo, hi))
    parser.add_argument("--fps", type=ranged("fps", *EpisodeSpec.RANGES["fps"]))
    parser.add_argument("--dropout", type=ranged("dropout", 0.0, 1.0, hi_open=True))
    args = parser.parse_args(["--max-time", str(hi), "--fps", "30", "--dropout", "0"])
    assert args.max_time == hi and type(args.max_time) is float and args.fps == 30 and type(args.fps) is int
    for argv, message in [
        (["--max-time", "nan"], f"argument --max-time: must lie in [{lo}, {hi}], got nan"),
        (["--max-time", str(hi * 2)], f"argument --max-time: must lie in [{lo}, {hi}], got {hi * 2}"),
        (["--max-time", "soon"], "argument --max-time: must be a number, got 'soon'"),
        (["--fps", "1.5"], "argument --fps: must be an integer, got '1.5'"),
        (["--fps", "0"], "argument --fps: must lie in [1, 120], got 0"),
        (["--dropout", "1"], "argument --dropout: must lie in [0.0, 1.0), got 1"),
    ]:
        with pytest.raises(SystemExit) as exc:
            parser.parse_args(argv)
        assert exc.value.code == 2
        assert message in capsys.readouterr().err


def test_nomj_fields_sits_at_the_bottom():
    """nomj.fields imports nothing from nomj (every module may use it)."""
    import nomj.fields

    tree = ast.parse(Path(nomj.fields.__file__).read_text())
    imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    imported += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and not n.level]
    assert not [m for m in imported if m == "nomj" or m.startswith("nomj.")]
    assert not [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.level]
