"""Strict JSON for every file nomj writes: no NaN/Infinity, atomic writes, readers that say where.

Python's ``json`` writes ``NaN`` and ``Infinity`` by default, which strict parsers (and
``json.loads(..., parse_constant=...)`` that raises) reject. :func:`dumps` replaces every
non-finite float with ``null`` and lists the replaced keys under ``"_nonfinite"`` in the dict that
held them (the reason, e.g. ``{"cost": null, "_nonfinite": {"cost": "nan"}}``); numpy scalars and
arrays become plain JSON. :func:`write_json`/:func:`write_text` write a temporary file beside the
target and rename it over (a reader never sees half a file); :func:`read_jsonl` names the file
and line of a bad line (reading accepts the ``NaN`` of files written by older versions).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np


def sanitize(obj):
    """A copy of ``obj`` that strict JSON can hold (see the module docstring)."""
    if isinstance(obj, dict):
        out, bad = {}, {}
        for k, v in obj.items():
            if isinstance(v, (float, np.floating)) and not math.isfinite(float(v)):
                out[str(k)], bad[str(k)] = None, repr(float(v))
            else:
                out[str(k)] = sanitize(v)
        if bad:
            out["_nonfinite"] = {**out.get("_nonfinite", {}), **bad} if isinstance(out.get("_nonfinite"), dict) else bad
        return out
    if isinstance(obj, (list, tuple)):
        return [sanitize(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return sanitize(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj, **kwargs) -> str:
    return json.dumps(sanitize(obj), allow_nan=False, default=str, **kwargs)


def write_text(path, text: str) -> Path:
    """Write atomically: a temporary file in the same folder, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def write_json(path, obj, indent: int | None = 2) -> Path:
    return write_text(path, dumps(obj, indent=indent) + "\n")


def _reject(name):
    raise ValueError(f"non-standard JSON constant {name}")


def loads(text: str, where: str = "JSON", strict: bool = False):
    """Parse JSON, naming ``where`` on an error. Lenient by default: files of older nomj versions
    hold ``NaN``; ``strict`` rejects it, as strict parsers do."""
    try:
        return json.loads(text, parse_constant=_reject) if strict else json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{where}: not valid JSON ({exc})") from None


def read_json(path):
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    return loads(path.read_text(), str(path))


def read_jsonl(path):
    """The objects of a JSON-lines file; a bad line raises naming ``file:line``."""
    path = Path(path)
    out = []
    with open(path) as fh:
        for i, line in enumerate(fh, 1):
            if line.strip():
                out.append(loads(line, f"{path}:{i}"))
    return out
