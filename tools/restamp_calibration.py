"""Re-stamp a compute calibration after a refactor that left the controllers' work unchanged.

A calibration holds, per controller, the identity (name, parameters, source hash) of the version it
was fitted on, and ``compute = "modelled"`` refuses a controller whose source changed since. A
refactor that moves or re-imports code changes the source hash without changing what the
controller does; when ``tools/rows_oracle.py`` shows the rows of both trees equal, the fitted
models still hold, and refitting would only add the fit's noise. This writes each controller's
current identity into the file and records what it did (``restamped``: from, to, why) beside the
calibration's own ``command``::

    python tools/restamp_calibration.py nomj/data/compute_calibration.json --why "refactor, rows equal (tools/rows_oracle.py cc5ccd9 .)"

Anything else (a controller that now plans differently) needs `nomj compute calibrate`. A new
controller is calibrated into a file of its own and added with ``--add`` (its entries, with the
command, machine and time of their fit, join the file; the others' fits are not touched)::

    nomj compute calibrate --controllers nav-nlp-mpc,nav-no-mpc --out runs/calibration-nav.json
    python tools/restamp_calibration.py nomj/data/compute_calibration.json --add runs/calibration-nav.json --why "new controllers"
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("file", type=Path)
    p.add_argument("--why", required=True, help="the evidence that the controllers' work is unchanged")
    p.add_argument("--add", type=Path, default=None, help="a calibration file whose controllers join this one")
    args = p.parse_args(argv)
    from nomj.eval.episode.spec import resolve_controller
    from nomj.jsonio import write_json

    data = json.loads(args.file.read_text())
    if args.add is not None:
        extra = json.loads(args.add.read_text())
        if extra.get("format") != data.get("format"):
            print(f"--add: {args.add} is of format {extra.get('format')!r}, {args.file} of {data.get('format')!r}")
            return 2
        fitted = {
            k: extra[k]
            for k in ("command", "created", "machine", "suites", "split", "max_time_s", "shared_units")
            if k in extra
        }
        for name, entry in extra["controllers"].items():
            data["controllers"][name] = {**entry, "fitted": fitted}
        if "shared_units" in extra:  # the route search's price the added fits took as given
            data["shared_units"] = extra["shared_units"]
        data.setdefault("added", []).append({"controllers": sorted(extra["controllers"]), **fitted, "why": args.why})
        print(f"added {', '.join(sorted(extra['controllers']))} from {args.add}")
    changes = []
    for name, entry in data["controllers"].items():
        now = json.loads(json.dumps(resolve_controller(name).identity()))
        if entry.get("identity") != now:
            changes.append({"controller": name, "from": entry.get("identity", {}).get("version"), "to": now["version"]})
            entry["identity"] = now
    if not changes:
        if args.add is not None:
            write_json(args.file, data, indent=1)
            return 0
        print("every controller's identity is current; nothing to do")
        return 0
    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    data.setdefault("restamped", []).append({"at": stamp, "why": args.why, "controllers": changes})
    write_json(args.file, data, indent=1)
    for c in changes:
        print(f"{c['controller']}: {c['from']} -> {c['to']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
