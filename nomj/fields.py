"""One validator for every number a user sets: a dataclass field or a command-line flag.

A class declares the range of each of its numeric fields as data, ``RANGES = {field: (lo, hi)}``
(``None``: unbounded on that side; a :class:`Range` for an open end), and checks them all with
:func:`check_ranges`; one value is checked by :func:`check_range`; a flag takes its value through
the ``argparse`` type :func:`ranged`. All three apply the same rules, in this order:

* a bool is no number (``True`` is refused where a number goes);
* an integer field takes an ``int`` only (``1.0`` is refused), a number field an ``int`` or a ``float``;
* a float must be finite (``nan`` and ``inf`` are refused; ``finite=False`` lets ``inf`` through);
* the value lies within the bounds, each closed unless declared open (a non-finite value of a
  field bounded on both sides is told the range).

The message names the field: ``"<field>: must lie in [lo, hi], got <value>"`` (``(`` / ``)`` for an
open end; ``must be >= lo`` where only one side is bounded). This module imports nothing from nomj:
it sits at the bottom of the tree.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

__all__ = ["Range", "as_floats", "check_range", "check_ranges", "problem", "ranged"]


class Range(tuple):
    """``(lo, hi)`` with open or closed ends: it unpacks as ``lo, hi`` like the plain tuple of a
    closed range, and carries ``lo_open`` / ``hi_open``."""

    lo_open: bool
    hi_open: bool

    def __new__(cls, lo=None, hi=None, *, lo_open: bool = False, hi_open: bool = False):
        self = super().__new__(cls, (lo, hi))
        self.lo_open, self.hi_open = bool(lo_open), bool(hi_open)
        return self

    def __reduce__(self):
        return (_range, (self[0], self[1], self.lo_open, self.hi_open))

    def __repr__(self):
        return f"Range({self[0]!r}, {self[1]!r}, lo_open={self.lo_open}, hi_open={self.hi_open})"


def _range(lo, hi, lo_open, hi_open) -> Range:
    return Range(lo, hi, lo_open=lo_open, hi_open=hi_open)


def _bounds(lo, hi, lo_open: bool, hi_open: bool) -> str:
    """The bounds as a message says them: ``[lo, hi]``, ``(lo, hi]``..., or ``>= lo`` / ``< hi``."""
    if lo is not None and hi is not None:
        return f"lie in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if lo is not None:
        return f"be {'>' if lo_open else '>='} {lo}"
    return f"be {'<' if hi_open else '<='} {hi}"


def problem(
    value,
    lo=None,
    hi=None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
    finite: bool = True,
    shown: str | None = None,
) -> str | None:
    """What is wrong with ``value`` against the bounds, as ``"must ..., got <value>"``; ``None``: nothing.
    ``shown``: how the message quotes the value (default ``repr(value)``)."""
    got = repr(value) if shown is None else shown
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind):
        return f"must be {'an integer' if integer else 'a number'}, got {got}"
    if isinstance(value, float) and (math.isnan(value) or (finite and math.isinf(value))):  # an int is finite
        if lo is not None and hi is not None:  # out of any two-sided range
            return f"must {_bounds(lo, hi, lo_open, hi_open)}, got {got}"
        return f"must be finite, got {got}"
    low = lo is not None and (value <= lo if lo_open else value < lo)
    high = hi is not None and (value >= hi if hi_open else value > hi)
    if low or high:
        return f"must {_bounds(lo, hi, lo_open, hi_open)}, got {got}"
    return None


def check_range(
    value,
    name: str,
    lo=None,
    hi=None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
    finite: bool = True,
):
    """``value`` if it is a number within the bounds (:func:`problem`), else ``ValueError("<name>: must ...")``."""
    wrong = problem(value, lo, hi, lo_open=lo_open, hi_open=hi_open, integer=integer, finite=finite)
    if wrong:
        raise ValueError(f"{name}: {wrong}")
    return value


def _is_integer(f: dataclasses.Field) -> bool:
    """An integer field: its default is an ``int`` (or, with no plain default, it is annotated ``int``)."""
    if f.default is not dataclasses.MISSING:
        return isinstance(f.default, int) and not isinstance(f.default, bool)
    return f.type in (int, "int")


def check_ranges(obj, ranges: dict | None = None, *, finite: bool = True) -> None:
    """Check every field of the dataclass instance ``obj`` that ``ranges`` declares (default:
    ``obj.RANGES``), in the order of the dataclass's fields: an integer field (its default an
    ``int``) takes ints, the others numbers; each value within its ``(lo, hi)`` or :class:`Range`.
    Raises ``ValueError`` naming the first field that fails."""
    ranges = obj.RANGES if ranges is None else ranges
    fields = {f.name: f for f in dataclasses.fields(obj)}
    unknown = sorted(set(ranges) - set(fields))
    if unknown:
        raise TypeError(f"{type(obj).__name__}: ranges declared for no field: {', '.join(unknown)}")
    for name, f in fields.items():
        if name not in ranges:
            continue
        bounds = ranges[name]
        lo, hi = bounds
        check_range(
            getattr(obj, name),
            name,
            lo,
            hi,
            lo_open=getattr(bounds, "lo_open", False),
            hi_open=getattr(bounds, "hi_open", False),
            integer=_is_integer(f),
            finite=finite,
        )


def as_floats(obj) -> None:
    """An ``int`` given to a float field (its default a ``float``) of the frozen dataclass ``obj``
    becomes that ``float``: ``1`` and ``1.0`` make one spec (and one sweep key)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(f.default, float) and isinstance(v, int) and not isinstance(v, bool):
            object.__setattr__(obj, f.name, float(v))


def ranged(
    name: str,
    lo=None,
    hi=None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool | None = None,
    finite: bool = True,
):
    """An ``argparse`` type for a flag that sets the number ``name``: the same rules as
    :func:`check_range`. An error is an ``argparse.ArgumentTypeError`` whose text is the rule and the
    text given (``must lie in [0.0, 3600.0], got 1e9``); argparse puts the flag before it
    (``argument --max-time: ...``) and exits with status 2. ``integer``: parse as an ``int``
    (default: when every given bound is an ``int``). E.g.::

        parser.add_argument("--max-time", type=ranged("max_time", *EpisodeSpec.RANGES["max_time"]))
    """
    if integer is None:
        given = [b for b in (lo, hi) if b is not None]
        integer = bool(given) and all(isinstance(b, int) and not isinstance(b, bool) for b in given)

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be {'an integer' if integer else 'a number'}, got {text!r}"
            ) from None
        wrong = problem(
            value, lo, hi, lo_open=lo_open, hi_open=hi_open, integer=integer, finite=finite, shown=str(text)
        )
        if wrong:
            raise argparse.ArgumentTypeError(wrong)
        return value

    parse.__name__ = name  # argparse's "invalid <name> value" if anything else goes wrong
    return parse
