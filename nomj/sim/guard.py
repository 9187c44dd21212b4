"""A controller's code runs under guard: whatever it raises or however long it takes, the harness
goes on and records a fault.

nomj does not trust a controller (:mod:`nomj.api`): it may raise anything — ``SystemExit``,
``KeyboardInterrupt``, an error at import or at build — or never return. :class:`Guard` runs each
call (``reset``, ``act``, and reading the action it returned) so that

* every exception a controller raises, ``BaseException`` included, becomes a :class:`ControllerFault`
  naming the controller and the call, which the step loop records as the episode's ``fault``;
* a real Ctrl-C of the user is not the controller's: a SIGINT handler installed for the episode
  (:func:`user_interrupts`) marks it, and the guard lets that ``KeyboardInterrupt`` through, so the
  command stops and keeps what it wrote, as it always did;
* a call longer than the limit (``EpisodeSpec.call_limit``) is a fault: on a POSIX main thread a
  ``SIGALRM`` timer interrupts it at the limit (re-fired every ``REFIRE_S`` should the controller
  swallow the interrupt); elsewhere (another thread, no ``SIGALRM``) the call runs to its end and is
  then faulted for its length. A call stuck inside C code that never returns to the interpreter
  cannot be interrupted from within the process; a sweep worker's death is then the sweep's row.

A call that does not come back at all — it swallows every interrupt, or it is stuck in C code that
holds the interpreter — is stopped from outside its process where there is an outside: a sweep
worker publishes each call's deadline (:func:`set_beacon`), and the sweep's main process stops a
worker whose call is :data:`STUCK_GRACE_S` past it, recording the episode as the controller's fault.
In a process of its own (``nomj episode``, ``--workers 0``) the watchdog ends the process at that
point with a message (exit code 3), and a Ctrl-C the controller swallows ends it after
:data:`CTRL_C_GRACE_S` (exit code 130); code that holds the interpreter in C cannot be stopped from
within its process at all.

In-process containment stops what a controller raises and how long it blocks; it is not a sandbox
against code that sets out to rewire the interpreter (replace signal handlers, walk the garbage
collector to the simulation). The scores never read an object handed to a controller
(:class:`nomj.sim.simulation.Simulation` hands out copies), so a controller can spoil only its own view.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time

#: how often the watchdog looks at the call in progress, s (a call is stopped within this of its limit)
POLL_S = 0.05
#: a call still running this long past its limit is stuck: its process is stopped (module docstring), s
STUCK_GRACE_S = 10.0
#: a call still running this long after the user's Ctrl-C swallowed it: the process ends, s
CTRL_C_GRACE_S = 2.0

_USER_SIGINT = [False]
_SIGINT_AT = [0.0]  # monotonic time of the user's last Ctrl-C
#: a sweep worker's shared value (``multiprocessing.RawValue("d")``): the monotonic deadline of the
#: call in progress, 0 between calls; the sweep's main process reads it (:func:`set_beacon`)
_BEACON = [None]


def set_beacon(value) -> None:
    """Publish every guarded call's deadline (``time.monotonic()`` + limit; 0 between calls) in
    ``value.value``, for a watcher in another process: a sweep worker's main process stops the
    worker when a call is :data:`STUCK_GRACE_S` past it. None: no watcher (the watchdog then ends
    this process itself)."""
    _BEACON[0] = value


class ControllerFault(Exception):
    """A controller call that raised or ran over its limit; the message names the controller and
    the call, ``detail`` holds the controller's traceback (when it raised)."""

    def __init__(self, message: str, detail: str = ""):
        super().__init__(message)
        self.detail = detail


class InvalidAction(ValueError):
    """What a controller answered is not a valid :class:`nomj.api.Action` (the message names the field)."""


class _CallTimeout(BaseException):
    """Raised inside a controller call at its limit (a BaseException: ``except Exception`` in the
    controller does not swallow it)."""


def _on_sigint(signum, frame):
    _USER_SIGINT[0] = True
    _SIGINT_AT[0] = time.monotonic()
    raise KeyboardInterrupt


@contextlib.contextmanager
def user_interrupts():
    """Mark a real Ctrl-C for the block: a ``KeyboardInterrupt`` then stops the command even when it
    lands inside a controller's call, while one the controller raises itself is its fault. Only on
    the main thread, and only where SIGINT has Python's default handler (a sweep worker ignores
    SIGINT: every ``KeyboardInterrupt`` there is the controller's)."""
    main = threading.current_thread() is threading.main_thread()
    if not main or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield  # a worker, another thread, or inside an outer block (its handler marks the Ctrl-C)
        return
    _USER_SIGINT[0] = False
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def user_interrupted() -> bool:
    """Whether the last ``KeyboardInterrupt`` inside :func:`user_interrupts` was a real Ctrl-C."""
    return _USER_SIGINT[0]


class _Watchdog:
    """One daemon thread per process: every :data:`POLL_S` it looks at the guarded call in progress
    and, past its deadline, sends the main thread ``SIGALRM`` (again each poll until the call ends:
    a controller that swallows the interrupt is interrupted again). A call costs the guard two
    assignments; the thread sleeps in between."""

    def __init__(self):
        self.deadline: float | None = None  # perf_counter time; None between calls
        self.name = ""  # the controller of the call in progress (for the message that ends the process)
        #: held while an interrupt is sent: a guard that ends takes it before it restores SIGALRM's
        #: old handler, so no interrupt meant for a call arrives under the default (which kills)
        self.lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="nomj-call-limit", daemon=True)
        self._thread.start()

    def _run(self):
        main = threading.main_thread().ident
        while True:
            time.sleep(POLL_S)
            deadline = self.deadline
            if deadline is None:
                continue
            now = time.perf_counter()
            if _BEACON[0] is None:  # no watcher outside: a call that never comes back ends the process
                if now > deadline + STUCK_GRACE_S:
                    _stop(3, f"controller {self.name}: a call is {STUCK_GRACE_S:g} s past its call limit and "
                             "ignores every interrupt; nomj stops")  # fmt: skip
                if _USER_SIGINT[0] and time.monotonic() > _SIGINT_AT[0] + CTRL_C_GRACE_S:
                    _stop(130, f"controller {self.name} swallowed your Ctrl-C; nomj stops")
            if now > deadline:
                with self.lock:
                    if self.deadline is not None:
                        signal.pthread_kill(main, signal.SIGALRM)


def _stop(code: int, message: str) -> None:
    import os
    import sys

    print(f"nomj: {message} (exit code {code})", file=sys.stderr, flush=True)
    os._exit(code)


_WATCHDOG: list[_Watchdog] = []


class Guard:
    """Runs a controller's calls (module docstring); a context manager around the episode (it
    installs the ``SIGALRM`` handler that stops a call at its limit).

    Args:
        name: the controller, as its fault messages name it.
        limit_s: the most seconds one call may take (finite, > 0).
    """

    def __init__(self, name: str, limit_s: float):
        if isinstance(limit_s, bool) or not (
            isinstance(limit_s, (int, float)) and math.isfinite(limit_s) and limit_s > 0
        ):
            raise ValueError(f"call_limit: must be a finite number of seconds > 0, got {limit_s!r}")
        self.name, self.limit_s = name, float(limit_s)
        self._watchdog = None
        self._previous = None

    def __enter__(self):
        main = threading.current_thread() is threading.main_thread()
        if main and hasattr(signal, "pthread_kill"):
            if not _WATCHDOG:
                _WATCHDOG.append(_Watchdog())
            self._watchdog = _WATCHDOG[0]
            self._watchdog.name = self.name
            self._previous = signal.signal(signal.SIGALRM, self._on_alarm)
        return self

    def __exit__(self, *exc):
        if self._watchdog is not None:
            with self._watchdog.lock:
                self._watchdog.deadline = None
            signal.signal(signal.SIGALRM, self._previous if self._previous is not None else signal.SIG_DFL)
            self._watchdog = None
        return False

    def _on_alarm(self, signum, frame):
        if self._watchdog is not None and self._watchdog.deadline is not None:
            raise _CallTimeout

    def call(self, what, fn, *args):
        """``fn(*args)``, or :class:`ControllerFault` if it raised or ran over the limit. ``what``
        names the call in the message: a string, or ``(name, step, t)`` (formatted only for a
        fault: ``act at step 12 (t = 0.60 s)``)."""
        dog, beacon = self._watchdog, _BEACON[0]
        t0 = time.perf_counter()
        if dog is not None:
            dog.deadline = t0 + self.limit_s
        if beacon is not None:
            beacon.value = time.monotonic() + self.limit_s
        try:
            out = fn(*args)
            self._end(dog, beacon)  # an alarm from here on is not the call's
        except _CallTimeout:
            self._end(dog, beacon)
            raise ControllerFault(self._over(what, time.perf_counter() - t0)) from None
        except InvalidAction as exc:
            self._end(dog, beacon)
            raise ControllerFault(f"controller {self.name}: {_where(what)} returned an invalid action: {exc}") from None
        except BaseException as exc:
            self._end(dog, beacon)
            if isinstance(exc, KeyboardInterrupt) and user_interrupted():
                raise  # the user's Ctrl-C: the command stops
            if isinstance(exc, SystemExit):
                detail = f"SystemExit (exit code {exc.code!r})"
            else:
                detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            import traceback

            tb = "".join(traceback.format_exception(exc, limit=-3))
            raise ControllerFault(f"controller {self.name}: {_where(what)} raised {detail}", tb) from None
        if user_interrupted():  # the user's Ctrl-C, swallowed by the controller: the command stops all the same
            raise KeyboardInterrupt
        wall = time.perf_counter() - t0
        if wall > self.limit_s:
            raise ControllerFault(self._over(what, wall))
        return out

    @staticmethod
    def _end(dog, beacon) -> None:
        if dog is not None:
            dog.deadline = None
        if beacon is not None:
            beacon.value = 0.0

    def _over(self, what: str, wall: float) -> str:
        return (
            f"controller {self.name}: {_where(what)} ran over the call limit of {self.limit_s:g} s "
            f"(stopped after {wall:.2f} s; --call-limit sets it)"
        )


def _where(what) -> str:
    if isinstance(what, tuple):
        name, step, t = what
        return f"{name} at step {step} (t = {t:.2f} s)"
    return str(what)
