"""Every command the README and docs/*.md show is one nomj takes, and runs.

The commands are extracted from the text itself: each line of a ```bash block, and each inline
`` `nomj ...` `` span (the synopses of docs/commands.md, the commands beside the tables of
docs/results.md). Every one is checked against the real parser, :func:`nomj.cli.build_parser`:
each subcommand and flag must be one the parser has under exactly that name (argparse would
otherwise take a renamed flag's old name as an abbreviation of the new one), and a complete
command must parse; prose that only names a command (`` `nomj eval` ``) is checked for its names.
That is the fast test. The slow one runs each command in a short form: :func:`short_form` lowers
the work numbers (episodes, steps, tasks, workers, simulated time), gives the work-size flags a
command leaves at a large default, and keeps outputs in a workspace; it never drops or renames a
flag of the doc, so a renamed flag fails there too.

A synopsis's placeholders (``FAMILY``, ``RUN_DIR``, ``runs/stress/<folder>``) are resolved by
:data:`PLACEHOLDERS`; a folder is the one an earlier command wrote (a document's commands run in
its order, in one workspace). The shell commands that are not nomj's (:data:`NOT_NOMJ`), the nomj
commands that are not run (:data:`NOT_RUN`) and those that fail today for a fault elsewhere
(:data:`BROKEN`) are listed with the reason; all of them are parsed.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import io
import json
import os
import re
import select
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = ("README.md", *sorted(f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md")))

# ---- what the docs show ---------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DocCommand:
    """One command of a document: where it is, its text (whitespace collapsed), and whether it is
    inline prose (a `` `nomj ...` `` span) rather than a line of a shell block."""

    doc: str
    line: int
    text: str
    inline: bool

    @property
    def where(self) -> str:
        return f"{self.doc}:{self.line}"


_SEPARATORS = {"&&", "||", ";", "|", "&"}


def _shell_words(line: str) -> list[str]:
    """Words and separators of a shell line, comments dropped. ``<`` and ``>`` are no separators:
    ``runs/stress/<folder>`` is one word (a placeholder); :func:`_segments` cuts redirections."""
    lex = shlex.shlex(line, posix=True, punctuation_chars=";&|")
    lex.whitespace_split = True
    return list(lex)


def _segments(line: str) -> list[list[str]]:
    """A shell line's simple commands, redirections (``> log 2>&1``) cut off."""
    line = re.sub(r"\s\d*>>?&?\s*\S+", " ", line)
    out, cur = [], []
    for w in _shell_words(line):
        if w in _SEPARATORS:
            out.append(cur)
            cur = []
        else:
            cur.append(w)
    out.append(cur)
    return [s for s in out if s]


def normal(text: str) -> str:
    """A command's text with its quoting normalized (what :data:`NOT_RUN` is keyed by)."""
    return shlex.join(_shell_words(text))


def is_nomj(argv: list[str]) -> bool:
    return bool(argv) and (argv[0] == "nomj" or argv[0].endswith("/nomj"))


def extract(doc: str, text: str) -> tuple[list[DocCommand], list[DocCommand]]:
    """The nomj commands of one document, in its order, and its other shell commands.

    A block that starts with ``#!`` is a script: only its nomj command lines are taken (its
    loops and pipes are not commands a reader types)."""
    nomj, other = [], []
    for m in re.finditer(r"```(\w*)\n(.*?)```", text, re.S):
        if m.group(1) not in ("bash", "sh", "shell", "console"):
            continue
        first = text[: m.start(2)].count("\n") + 1
        body = m.group(2).replace("\\\n", " ")
        script = body.startswith("#!")
        for k, line in enumerate(body.splitlines()):
            if script and not re.search(r"(^|[\s/])nomj\s", line):
                continue
            for argv in _segments(line):
                cmd = DocCommand(doc, first + k, shlex.join(argv), inline=False)
                (nomj if is_nomj(argv) else other).append(cmd)
    prose = re.sub(r"```.*?```", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    for m in re.finditer(r"`([^`]+)`", prose):
        span = " ".join(m.group(1).split())
        if re.match(r"(\.venv/bin/)?nomj( |$)", span):
            nomj.append(DocCommand(doc, prose[: m.start()].count("\n") + 1, span, inline=True))
    nomj.sort(key=lambda c: c.line)
    return nomj, other


@functools.cache
def documented() -> tuple[tuple[DocCommand, ...], tuple[DocCommand, ...]]:
    nomj, other = [], []
    for doc in DOC_FILES:
        a, b = extract(doc, (ROOT / doc).read_text())
        nomj += a
        other += b
    return tuple(nomj), tuple(other)


# ---- from a doc's text to argv ---------------------------------------------------------------

#: A synopsis's placeholders and what they stand for when parsed (a string) or run (a function of
#: the runner, which may make the thing first: a copy of a checkpoint, the folder of a sweep).
PLACEHOLDERS = {
    "FAMILY": "unicycle-v1",
    "ID": "unicycle-v1",
    "N": "2",
    "K": "1",
    "S": "7",  # a seed of the split (record-views --first-seed)
    "NAME": "static-v1",
    "REF": "no-mpc",
    "EXPERIMENT": "unicycle",
    "A,B": "friction,mass",
    "PREVIOUS_STAGE.pt": "nomj/checkpoints/delivery-robot-v2.pt",  # v3 was fine-tuned from v2
    "$D": "probe/run",
    "FILE": lambda run, argv: run.calibration(),
    "PATH": lambda run, argv: run.checkpoint_copy(),
    "RUN_DIR": lambda run, argv: run.latest("episode" if argv[:1] == ["render"] else "sweep"),
    "runs/stress/<folder>": lambda run, argv: run.latest("sweep", under="runs/stress"),
}

#: The value a synopsis's ``--flag ...`` stands for.
ELLIPSIS_VALUES = {"--controllers": "no-mpc", "--suites": "static-v1", "--axes": "friction"}


def _placeholder(word: str):
    if word in PLACEHOLDERS:
        return PLACEHOLDERS[word]
    if re.fullmatch(r"[A-Z][A-Z_]*", word) or "<" in word:
        raise KeyError(f"placeholder {word!r}: add it to PLACEHOLDERS")
    return None


def argv_variants(text: str, runner=None) -> list[list[str]]:
    """The argv (without ``nomj``) of a command as written, one per alternative of a synopsis.

    Optional parts ``[...]`` are taken, ``a / b`` alternatives each give a variant, ``{x,y}`` and
    ``easy/medium/hard`` values their first choice (not the folder a command writes: ``--out a/b``), ``--flag ...`` the value of
    :data:`ELLIPSIS_VALUES`, a bare ``...`` (more flags) nothing, placeholders their value of
    :data:`PLACEHOLDERS` (resolved by ``runner`` when given)."""
    words = [w.replace("[", "").replace("]", "") for w in _shell_words(text)]
    words = [w for w in words if w]
    pieces, cur = [], []
    for w in words:
        if w == "/":
            pieces.append(cur)
            cur = []
        else:
            cur.append(w)
    pieces.append(cur)
    variants = [pieces[0]] + [pieces[0][: len(pieces[0]) - len(p)] + p for p in pieces[1:]]
    out = []
    for words in variants:
        argv = []
        for w in words[1:]:
            if w == "...":
                if argv and argv[-1] in ELLIPSIS_VALUES:
                    argv.append(ELLIPSIS_VALUES[argv[-1]])
                continue
            w = w[:-3] if w.endswith("...") else w
            w = re.sub(r"\{([^,}]*),[^}]*\}", r"\1", w)
            # a written folder (`--out runs/leaderboard/board`) is a path, not `easy/medium/hard`
            if re.fullmatch(r"[a-z]+(/[a-z]+)+", w) and argv and argv[-1].startswith("--") and argv[-1] not in WRITES:
                w = w.split("/")[0]
            value = _placeholder(w)
            if value is not None:
                w = value if isinstance(value, str) else (value(runner, argv) if runner else w)
            argv.append(w)
        out.append(argv)
    return out


# ---- checking argv against the parser --------------------------------------------------------


def _subcommands(parser):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return a
    return None


def _is_flag(word: str) -> bool:
    return word.startswith("-") and len(word) > 1 and not re.fullmatch(r"-[\d.e+-]+", word)


def names_check(argv: list[str], parser=None) -> tuple[list[str], list[str], argparse.ArgumentParser]:
    """Every subcommand and flag of ``argv`` under exactly its name: the errors, the subcommand
    path and the parser it reaches. Values are consumed as each flag's ``nargs`` says."""
    from nomj.cli import build_parser

    cur = parser or build_parser()
    errors, path, i = [], [], 0
    while i < len(argv):
        word = argv[i]
        i += 1
        if _is_flag(word):
            name = word.split("=", 1)[0]
            action = cur._option_string_actions.get(name)
            if action is None:
                errors.append(f"`nomj {' '.join(path)}` has no flag {name}")
                continue
            if isinstance(action, argparse._HelpAction):
                break
            if "=" in word or action.nargs == 0:
                continue
            if action.nargs is None:
                i += 1
            elif action.nargs == "?":
                i += int(i < len(argv) and not _is_flag(argv[i]))
            elif action.nargs in ("*", "+"):
                while i < len(argv) and not _is_flag(argv[i]):
                    i += 1
            else:
                i += int(action.nargs)
        else:
            sub = _subcommands(cur)
            if sub is not None:
                if word not in sub.choices:
                    errors.append(f"`nomj {' '.join(path)}` has no subcommand {word!r}")
                    break
                cur = sub.choices[word]
                path.append(word)
    return errors, path, cur


def parse_error(argv: list[str], parser=None) -> str | None:
    """argparse's complaint about ``argv``, or None (``--help`` parses)."""
    from nomj.cli import build_parser

    parser = parser or build_parser()
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(argv)
    except SystemExit as exc:
        if exc.code:
            return err.getvalue().strip().splitlines()[-1]
    return None


def check(cmd: DocCommand, parser=None) -> tuple[str, list[str]]:
    """``("command", [])`` for a complete command that parses, ``("mention", [])`` for prose that
    names a command without its arguments (`` `nomj eval` ``, `` `nomj report --videos` ``),
    else ``("error", [what is wrong])``."""
    kinds, problems = [], []
    for argv in argv_variants(cmd.text):
        errors, _, _ = names_check(argv, parser)
        if errors:
            problems += errors
            continue
        err = parse_error(argv, parser)
        incomplete = err is not None and (
            "the following arguments are required" in err
            or (argv and f"argument {argv[-1]}" in err and "expected one argument" in err)
        )
        if err is None:
            kinds.append("command")
        elif cmd.inline and incomplete:
            kinds.append("mention")
        else:
            problems.append(err)
    if problems:
        return "error", [f"{cmd.where}: `{cmd.text}`: {p}" for p in problems]
    return ("mention" if "mention" in kinds else "command"), []


# ---- what is not run, and why ----------------------------------------------------------------

#: The shell commands of the docs that are not nomj's, and why they are not run here.
NOT_NOMJ = {
    "python3 -m venv .venv": "makes the virtual environment this test already runs in",
    '.venv/bin/pip install -c constraints.txt -e ".[test]"': "an install (network, minutes); CI runs it",
    ".venv/bin/python -m pytest -q": "the test suite itself",
    ".venv/bin/python -m pytest -q -m slow": "the slow test suite itself, this test among them",
    "source .venv/bin/activate": "shell state; the runner calls the venv's python directly",
    "cp runs/train/nav-v1-ft.pt nomj/checkpoints/nav-v1.pt": (
        "ships a 45-minute training run's output over the shipped operator (docs/checkpoints.md); "
        "the training command before it runs in short form"
    ),
    "cp runs/train/nav-v1-ft.pt.json nomj/checkpoints/nav-v1.pt.json": "the same run's record, shipped beside it",
    "cp runs/train/nav-v1-views.pt nomj/checkpoints/nav-v1.pt": (
        "ships the fifth run's output (the operator trained on its recorded views) over the shipped operator; "
        "the recording and training commands before it run in short form"
    ),
    "cp runs/train/nav-v1-views.pt.json nomj/checkpoints/nav-v1.pt.json": "the fifth run's record, shipped beside it",
    "cp runs/train/nav-v1-views2.pt.last nomj/checkpoints/nav-v1.pt": (
        "ships the sixth run's last step (the second round of views) over the shipped operator; "
        "the recording and training commands before it run in short form"
    ),
    "cp runs/train/nav-v1-views2.pt.last.json nomj/checkpoints/nav-v1.pt.json": "the sixth run's record, shipped beside it",
    "cp runs/train/nav-v1-views3.pt.last nomj/checkpoints/nav-v1.pt": (
        "ships the seventh run's last step (the third round of views) over the shipped operator; "
        "the recording and training commands before it run in short form"
    ),
    "cp runs/train/nav-v1-views3.pt.last.json nomj/checkpoints/nav-v1.pt.json": "the seventh run's record, shipped beside it",
}

#: Complete nomj commands of the docs that are parsed but not run, and why.
NOT_RUN = {
    'nomj eval delivery --controller "my_module:MyController(gain=2)" --episodes 50 --workers 2': (
        "the README's controller is a sketch (`...` bodies, no `gain` parameter); the guide's "
        "runnable GoStraight runs the same command shape in docs/controllers.md"
    ),
    "nomj eval delivery --controller go-straight": (
        "names the entry point of a package the guide asks you to write (`my_pkg`)"
    ),
    "nomj checkpoint nomj/checkpoints/delivery-robot-office-v2.pt --lineage lineage.json": (
        "writes the lineage into a shipped checkpoint's sidecar, from a lineage.json the doc does not ship"
    ),
    "nomj stress": "prose naming the command; its defaults sweep every axis at 30 seeds. Its concrete forms run",
    "nomj eval delivery": "prose naming the command; its concrete forms run",
    "nomj leaderboard": "prose naming the command (every controller on every suite); its concrete forms run",
    'nomj suite run static-v1 --split selection --controllers "nomj.controllers.ppo:PPO,nomj.controllers.ppo:PPO('
    "policy='runs/rl/ppo-v1-seed1.zip', sha256='aa9f9370b8cb2c8d')\" --episodes 300 --workers 2 --out runs/rl/selection": (
        "scores the policy of the docs' re-run (runs/rl/ppo-v1-seed1.zip, not shipped): its hash is that run's, "
        "which the short form of the re-run does not reproduce"
    ),
    "nomj leaderboard --suites walking-v1,crowd-v1,stress-medium-v1,office-v1 --split selection --controllers "
    "\"nomj.controllers.ppo:PPO,nomj.controllers.ppo:PPO(policy='runs/rl/ppo-v1-seed1.zip', "
    "sha256='aa9f9370b8cb2c8d')\" --episodes 90 --workers 2 --out runs/rl/selection-suites": (
        "the same re-run's policy on the other suites' selection seeds"
    ),
}


# ---- the fast test: every command parses -----------------------------------------------------


def test_every_documented_command_parses():
    from nomj.cli import build_parser

    parser = build_parser()
    commands, others = documented()
    assert len(commands) > 100 and {c.doc for c in commands} >= {"README.md", "docs/commands.md"}
    problems = [p for c in commands for p in check(c, parser)[1]]
    assert not problems, "\n".join(problems)
    unlisted = sorted({normal(c.text) for c in others} - {normal(k) for k in NOT_NOMJ})
    assert not unlisted, f"shell commands of the docs that are not nomj's: say why they are not run: {unlisted}"
    stale = sorted({normal(k) for k in NOT_RUN} - {normal(c.text) for c in commands})
    stale += sorted({normal(k) for k in NOT_NOMJ} - {normal(c.text) for c in others})
    assert not stale, f"listed but no longer in the docs: {stale}"


def test_a_synopsis_takes_its_first_choice_but_a_written_folder_is_a_path():
    argv = argv_variants("nomj stress --preset easy/medium/hard --out runs/leaderboard/board")
    assert argv == [["stress", "--preset", "easy", "--out", "runs/leaderboard/board"]]


def test_the_checker_reports_a_renamed_flag(monkeypatch):
    """A flag renamed in a doc, or in the code, fails the check, even where argparse would take
    the old name as an abbreviation of the new one."""
    from nomj.cli import build_parser

    parser = build_parser()
    readme = (ROOT / "README.md").read_text()
    renamed = readme.replace("--episodes 5 --workers 2", "--episode 5 --workers 2")
    assert renamed != readme
    commands, _ = extract("README.md", renamed)
    problems = [p for c in commands for p in check(c, parser)[1]]
    assert len(problems) == 1 and "`nomj stress` has no flag --episode" in problems[0], problems

    original = argparse._ActionsContainer.add_argument

    def rename(self, *names, **kw):  # the code renames --workers to --workers-count
        return original(self, *[("--workers-count" if n == "--workers" else n) for n in names], **kw)

    monkeypatch.setattr(argparse._ActionsContainer, "add_argument", rename)
    renamed_parser = build_parser()
    assert parse_error(["stress", "--workers", "2"], renamed_parser) is None  # argparse alone takes it
    commands, _ = documented()
    problems = [p for c in commands for p in check(c, renamed_parser)[1]]
    assert any("README.md" in p and "`nomj stress` has no flag --workers" in p for p in problems), problems


# ---- the slow test: every command runs, in a short form --------------------------------------

#: The most work a short form asks for: a documented value above it is lowered to it.
SHRINK = {
    "--episodes": 1,
    "--workers": 0,
    "--videos": 1,
    "--steps": 2,
    "--time-budget-s": 60,
    "--eval-every": 1,
    "--n-val": 4,
    "--n-train": 8,
    "--batch-size": 4,
    "--tasks": 2,
    "--n": 2,
    "--multistart": 2,
    "--max-time": 5,
    "--plans": 2,
    "--params": 2,
    "--kill-episodes": 3,
    "--batch": 2,
    "--seconds": 2,
    "--views": 6,
    "--views-val": 2,
    "--crowd-tasks": 2,
}
#: Where a command (the argv beginning so) needs more than :data:`SHRINK` gives: its least
#: allowed value, or what it needs to run (reproduce unicycle plots five instances).
SHRINK_FOR = {"dataset": {"--workers": 1}, "train-rl": {"--workers": 1}, "reproduce unicycle": {"--tasks": 5}}
#: The work flags a short form gives where the doc leaves them at their (large) default: to every
#: command that has the flag (None), or to the commands named.
ADD = {"--episodes": None, "--workers": None, "--tasks": None, "--n": None, "--max-time": None, "--plans": None}
ADD |= {"--params": None, "--kill-episodes": None, "--batch": None, "--seconds": None, "--views": None}
ADD |= {"--crowd-tasks": None}
ADD |= {"--steps": {"train", "train-rl"}, "--eval-every": {"train"}, "--n-val": {"train"}, "--n-train": {"train"}}

#: Inputs a command reads from the repository (everything else is relative to the workspace).
READS_FROM_ROOT = ("nomj/checkpoints/", "nomj/data/")
#: The flags whose value a command writes: kept relative, so inside the workspace (the docs'
#: training commands write `--out nomj/checkpoints/...`, the shipped files).
WRITES = {"--out", "--runs"}

#: The commands whose point is the video they render; every other episode gets ``--no-video``.
RENDERED = {"nomj episode --seed 3 --sensing lidar"}


def short_form(argv: list[str], parser, rendered: bool = False) -> list[str]:
    """``argv`` with less work: the numbers of :data:`SHRINK` lowered (or given, :data:`ADD`),
    ``--no-video`` for an episode that does not need its video, the repository's inputs by their
    absolute path. Every flag of ``argv`` is kept, under its name, in its place."""
    _, path, sub = names_check(argv, parser)
    caps = dict(SHRINK)
    for start, more in SHRINK_FOR.items():
        if argv[: len(start.split())] == start.split():
            caps.update(more)
    out, i = [], 0
    while i < len(argv):
        word = argv[i]
        out.append(word)
        i += 1
        if word in caps and i < len(argv):
            out.append(argv[i] if float(argv[i]) <= caps[word] else str(caps[word]))
            i += 1
        elif word in WRITES and i < len(argv):
            out.append(argv[i])
            i += 1
        elif word.startswith(READS_FROM_ROOT) and (ROOT / word).exists():
            out[-1] = str(ROOT / word)
    if "--help" in argv:
        return out
    for flag, where in ADD.items():
        if flag not in argv and flag in sub._option_string_actions and (where is None or path[0] in where):
            out += [flag, str(caps[flag])]
    video = {"--video", "--no-video"} & set(argv)
    if "--no-video" in sub._option_string_actions and not video and not rendered:
        out.append("--no-video")
    if path == ["compute", "calibrate"] and "--out" not in argv:  # its default is the shipped file
        out += ["--out", "calibration.json"]
    kept = [w for w in argv if _is_flag(w)]
    assert [w for w in out if _is_flag(w)][: len(kept)] == kept, (argv, out)
    return out


#: The loop of the process that runs one document's commands: ``nomj.cli.main`` on each argv it
#: is sent, its output into the command's log, its exit code back. One interpreter per document
#: rather than per command: the imports (torch, mujoco, casadi) are most of a short command.
CHILD = r"""
import json, os, sys
proto = os.fdopen(os.dup(1), "w")
from nomj.render import RenderBackendError, select_gl_backend
try:
    select_gl_backend()
except RenderBackendError:
    pass
from nomj.cli import main
for line in sys.stdin:
    job = json.loads(line)
    log = os.open(job["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(log, 1)
    os.dup2(log, 2)
    sys.argv = ["nomj", *job["argv"]]
    try:
        rc = main(job["argv"])
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    except BaseException:
        import traceback
        traceback.print_exc()
        rc = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os.close(log)
    proto.write(json.dumps({"rc": rc}) + "\n")
    proto.flush()
"""


class Runner:
    """Runs one document's commands in its order, in one workspace (a command finds the folder an
    earlier one wrote, as the reader's would; or, where that command's short form already ran for
    another document, the folder it wrote there), in one process (:data:`CHILD`)."""

    def __init__(self, ws: Path, cache: Path, timeout: float = 900):
        from nomj.cli import build_parser

        self.ws, self.parser, self.log, self.timeout, self.started = ws, build_parser(), [], timeout, 0.0
        (ws / "examples").symlink_to(ROOT / "examples")
        (ws / "logs").mkdir()
        env = {**os.environ, "NOMJ_CACHE": str(cache)}
        env.pop("NOMJ_WORKDIR", None)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CHILD],
            cwd=ws,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=open(ws / "logs" / "child.txt", "w"),
            text=True,
            start_new_session=True,  # its sweeps' workers with it, if it must be stopped
        )

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, 9)
                self.proc.wait()

    def latest(self, kind: str, under: str = ".") -> str:
        """The folder of the last sweep or episode written (under ``under``): in this document's
        workspace, else in another's."""
        marker = "sweep.json" if kind == "sweep" else "metrics.json"
        for where in (self.ws, *sorted(self.ws.parent.iterdir())):
            found = sorted((where / under).rglob(marker), key=lambda f: f.stat().st_mtime)
            if found:
                return str(found[-1].parent)
        raise AssertionError(f"no {kind} folder written yet under {self.ws.parent}/*/{under}")

    def calibration(self) -> str:
        path = self.ws / "calibration.json"
        if not path.exists():  # until `nomj compute calibrate --out FILE` writes one: the shipped one
            shutil.copy(ROOT / "nomj" / "data" / "compute_calibration.json", path)
        return str(path)

    def checkpoint_copy(self) -> str:
        (self.ws / "checkpoint").mkdir(exist_ok=True)
        for name in ("unicycle-v1.pt", "unicycle-v1.pt.json"):
            shutil.copy(ROOT / "nomj" / "checkpoints" / name, self.ws / "checkpoint" / name)
        return str(self.ws / "checkpoint" / "unicycle-v1.pt")

    def execute(self, argv: list[str]) -> tuple[int, str]:
        """``nomj ARGV`` in the workspace: its exit code and the tail of its output."""
        log = self.ws / "logs" / f"{len(self.log):03d}.txt"
        self.proc.stdin.write(json.dumps({"argv": argv, "log": str(log)}) + "\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout)
        line = self.proc.stdout.readline() if ready else ""
        if not line:
            os.killpg(self.proc.pid, 9)
            self.proc.wait()
            return -9, f"no answer in {self.timeout:g} s (or the process died)"
        tail = log.read_text(errors="replace").strip().splitlines()[-6:] if log.exists() else []
        return json.loads(line)["rc"], "\n    ".join(tail)

    def run(self, cmd: DocCommand, done: dict) -> list[str]:
        """Run ``cmd``'s short forms (each distinct one once: ``done``); the failures."""
        failures = []
        for argv in argv_variants(cmd.text, self):
            argv = short_form(argv, self.parser, rendered=cmd.text in RENDERED)
            if tuple(argv) in done:
                continue
            done[tuple(argv)] = cmd.where
            for flag, value in zip(argv, argv[1:]):
                assert flag not in WRITES or (self.ws / value).resolve().is_relative_to(self.ws.resolve()), argv
            if "--out" not in argv:  # a default folder is named to the second, as a reader's never collide
                time.sleep(max(0.0, self.started + 1.05 - time.time()))
            self.started, t0 = time.time(), time.perf_counter()
            rc, tail = self.execute(argv)
            self.log.append(f"{time.perf_counter() - t0:6.1f} s  rc {rc}  {cmd.where}: nomj {shlex.join(argv)}")
            broken = BROKEN.get(normal(cmd.text))
            if broken and rc == 0:
                failures.append(f"{cmd.where}: `{cmd.text}` runs now: take it out of BROKEN ({broken})")
            elif rc != 0 and not broken:
                failures.append(f"{cmd.where}: `{cmd.text}` as `nomj {shlex.join(argv)}`: exit {rc}\n    {tail}")
        return failures


#: Documented commands that fail today for a fault outside this test's reach, each with the
#: fault; the test checks that they still fail, so that a fix takes them off this list.
BROKEN: dict[str, str] = {}

#: What a document's commands need before they run: the guide's controller, as its reader saves it.
SETUP = {
    "docs/controllers.md": lambda ws: (ws / "my_controller.py").write_text(
        re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "controllers.md").read_text(), re.S)[0]
    )
}


@pytest.fixture(scope="module")
def workspaces(tmp_path_factory):
    """The documents' workspaces side by side, one T* cache for all (a reference time is solved once
    per task), and the short forms run so far: one shown in several documents runs once (`nomj
    bench latency` is shown twelve times)."""
    return tmp_path_factory.mktemp("docs"), tmp_path_factory.mktemp("cache"), {}


@pytest.fixture(scope="module")
def cache(workspaces):
    return workspaces[1]


@functools.cache
def runnable() -> tuple[DocCommand, ...]:
    """The documented commands the slow test runs: complete ones, less :data:`NOT_RUN`."""
    from nomj.cli import build_parser

    parser, skip = build_parser(), {normal(k) for k in NOT_RUN}
    return tuple(c for c in documented()[0] if normal(c.text) not in skip and check(c, parser)[0] == "command")


@pytest.mark.slow
@pytest.mark.parametrize("doc", sorted({c.doc for c in runnable()}, key=DOC_FILES.index))
def test_documented_commands_run(doc, workspaces):
    base, cache, done = workspaces
    ws = base / doc.replace("/", "_")
    ws.mkdir()
    if doc in SETUP:
        SETUP[doc](ws)
    runner = Runner(ws, cache)
    try:
        failures = [f for c in runnable() if c.doc == doc for f in runner.run(c, done)]
    finally:
        runner.close()
        print("\n".join(runner.log))
    assert not failures, "\n".join(failures)


# ---- the stress presets take each axis where it applies ---------------------------------------


def test_a_stress_sweep_takes_each_axis_where_it_applies():
    """The walkers' attention is stressed only where a crowd walks, the pedestrians' own speed only
    where none does: a preset and "every axis" leave out the one that cannot apply, and each row
    says which axes its setting moved. An axis asked for by name where it cannot apply is refused."""
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.stress import AXES, PRESETS, parse_axes, preset_axes, stress_jobs
    from nomj.sim.crowd import CrowdParams

    room = EpisodeSpec(video=False)
    crowd = EpisodeSpec(video=False, family="delivery-crowd-v1", crowd=CrowdParams(crowd_model="jupedsim"))
    assert parse_axes("all") is None and parse_axes("friction, mass") == ["friction", "mass"]
    for base, left_out in ((room, "attention"), (crowd, "pedestrian_speed")):
        settings = {j.labels["setting"]: j for j in stress_jobs(base, ["no-mpc"], [7], preset="medium")}
        assert {s.split("=")[0] for s in settings if "=" in s} == set(AXES) - {left_out}
        assert settings["nominal"].labels["applied_axes"] == []
        assert settings["friction=0.5"].labels["applied_axes"] == ["friction"]
        applied = preset_axes(base)
        assert applied == [n for n, a in AXES.items() if a.in_presets and n != left_out]
        for level, preset in enumerate(PRESETS[:2], start=1):
            job = settings[f"preset:{preset}"]
            assert job.labels["applied_axes"] == applied
            assert all(AXES[n].value(job.spec) == AXES[n].levels[level] for n in applied)
            assert AXES[left_out].value(job.spec) == AXES[left_out].nominal
        with pytest.raises(ValueError, match=f"axes: {left_out}"):
            stress_jobs(base, ["no-mpc"], [7], axes=["friction", left_out])
        with pytest.raises(ValueError, match=f"axes: {left_out}"):
            stress_jobs(base, ["no-mpc"], [7], grid=("friction", left_out))
    assert "attention=0.7" in settings  # with a crowd, the crowd's axis is swept


def test_modelled_compute_is_stressed_only_for_a_calibrated_controller(monkeypatch):
    """The compute axis prices each call by the calibration: a user's controller that it does not
    model is swept on every other axis (the guide's `nomj stress --preset easy --controllers
    my_controller:GoStraight`), and refused when the axis is named."""
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.stress import stress_jobs

    monkeypatch.chdir(ROOT)
    mine = "examples/pursuit.py:PursuitController"
    jobs = stress_jobs(EpisodeSpec(video=False), [mine, "no-mpc"], [7], preset="easy")
    compute = {j.spec.controller for j in jobs if j.labels["setting"].startswith("compute=")}
    assert compute == {"no-mpc"} and {j.spec.controller for j in jobs} == {mine, "no-mpc"}
    with pytest.raises(ValueError, match="axes: compute prices each call by a calibration that has no model"):
        stress_jobs(EpisodeSpec(video=False), [mine], [7], axes=["compute"])
    measured = EpisodeSpec(video=False, compute="measured")
    assert any(j.labels["setting"] == "compute=3.0" for j in stress_jobs(measured, [mine], [7], axes=["compute"]))


def test_an_axis_named_where_it_cannot_apply_ends_the_command_before_any_work(tmp_path, capsys):
    from nomj.cli import main

    out = tmp_path / "s"
    assert main(["stress", "--axes", "attention", "--episodes", "1", "--out", str(out), "--quiet"]) == 2
    assert "attention stresses a crowd; give --crowd-model jupedsim" in capsys.readouterr().err
    crowd = ["--family", "delivery-crowd-v1", "--crowd-model", "jupedsim"]
    assert main(["stress", *crowd, "--grid", "pedestrian_speed,mass", "--out", str(out), "--quiet"]) == 2
    assert "pedestrian_speed does not apply where a crowd walks" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["easy", "medium"])
def test_the_stress_presets_run_on_the_default_family(preset, tmp_path, cache):
    """The README's tour command, on the family it runs by default (no crowd), with a pool."""
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.stress import AXES, PRESETS, preset_axes

    env = {**os.environ, "NOMJ_CACHE": str(cache)}
    argv = ["stress", "--preset", preset, "--episodes", "1", "--workers", "2", "--quiet"]
    proc = subprocess.run([sys.executable, "-m", "nomj", *argv], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (sweep,) = tmp_path.glob("runs/stress/*/rows.jsonl")
    rows = [json.loads(line) for line in sweep.read_text().splitlines()]
    top = PRESETS.index(preset) + 1
    assert len(rows) == 2 * (1 + (len(AXES) - 1) * top + top)  # two controllers; the crowd's axis left out
    assert not any(r["setting"].startswith("attention") for r in rows)
    presets = [r for r in rows if r["setting"].startswith("preset:")]
    assert len(presets) == 2 * top and all(r["applied_axes"] == preset_axes(EpisodeSpec()) for r in presets)
    assert (sweep.parent / "report.html").is_file()
