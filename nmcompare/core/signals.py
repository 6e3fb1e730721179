"""Signals held back while work must not be cut in two.

SIGINT, SIGTERM and SIGHUP end a run (the CLI turns them into exit 128 + the signal), but
not at any point: inside a Mitsuba pass the modes' Python shaders run under Dr.Jit's
tracing, where an exception comes out as a RuntimeError of `drjit.custom(_RenderOp)` (or
leaves Dr.Jit's state half-recorded), and inside an output commit a half-renamed set would
stay. `deferred_signals` holds them back for such a block; one that came is raised again
when the block ends, so it takes effect between passes or after the commit.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator

DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
TEST_HOOK = "NMCOMPARE_TEST_SIGNAL_AT"
"""Tests only: `<point>:<SIGNAL>` makes the process send itself SIGNAL at a named point
(`lock` right after the lock file is opened, `temporary` right after a staged temporary
is made, `staging` right after a library's staging folder is made, `stage:<file name>`
after that file is staged, `staged`, `renamed:<k>` after the k-th rename, `committed`;
`trace` each time a mode's Python shader is traced inside a Mitsuba pass), so signals are
tested at fixed points, not by timing."""


def signal_hook(point: str) -> None:
    """Raise the signal that `NMCOMPARE_TEST_SIGNAL_AT` names for `point`, if any."""
    hook = os.environ.get(TEST_HOOK)
    if hook and hook.rpartition(":")[0] == point:
        signal.raise_signal(getattr(signal, hook.rpartition(":")[2]))


_lost: list[int] = []
"""Signals whose exception Python could not propagate (see `catch_lost_signals`)."""


def _is_signal_exception(exc) -> int | None:
    """The signal number an exception stands for (the CLI's `Interrupted`, a
    KeyboardInterrupt), or None."""
    if isinstance(exc, KeyboardInterrupt):
        return signal.SIGINT
    signum = getattr(exc, "signum", None)
    if isinstance(exc, BaseException) and not isinstance(exc, Exception):
        return signum if signum in DEFERRED_SIGNALS else None
    return None


@contextlib.contextmanager
def catch_lost_signals() -> Iterator[None]:
    """Inside it, a signal whose handler raised where Python cannot propagate an exception
    (a weakref callback or `__del__` run by the garbage collector) is kept, not lost:
    Python prints "Exception ignored in ..." with a traceback and runs on, so a SIGTERM
    1.06 s into `bench` ended in exit 0 with its outputs written (found by the fuzzer).
    `raise_lost_signal` raises it again at the next checkpoint (an output commit, the end
    of a deferred block, the end of a command)."""
    previous = sys.unraisablehook

    def hook(args):
        signum = _is_signal_exception(args.exc_value)
        if signum is None:
            previous(args)
        elif not _lost:
            _lost.append(signum)

    _lost.clear()
    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous
        _lost.clear()


def raise_lost_signal() -> None:
    """Send the process again the first signal `catch_lost_signals` kept, if any: its
    handler then raises where the caller stands (main thread only)."""
    if _lost and threading.current_thread() is threading.main_thread():
        signum = _lost.pop(0)
        _lost.clear()
        signal.raise_signal(signum)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT/SIGTERM/SIGHUP back inside the block; one that came is raised after it.

    Blocking with `pthread_sigmask` covers only the calling thread: a signal sent to the
    process can land on one of Dr.Jit's threads, and Python would still run its handler in
    the main thread mid-block. So the Python handlers are replaced too, by one that
    records the signal, and the first recorded signal is raised again once the block ends.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {
        signum: signal.signal(signum, lambda signum, frame: caught.append(signum))
        for signum in DEFERRED_SIGNALS
    }
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, DEFERRED_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a pending signal is recorded now
        for signum, handler in previous.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)
        if caught:
            signal.raise_signal(caught[0])
        raise_lost_signal()


def hold_signals() -> Callable[[], None]:
    """`deferred_signals` begun now and ended by calling what it returns, for something
    that is made and then guarded by a `try`: a signal between the two would leave it
    behind. Call the release first thing inside the `try` (a held signal is raised there)."""
    block = deferred_signals()
    block.__enter__()
    return lambda: block.__exit__(None, None, None)


def import_held(name: str):
    """`importlib.import_module(name)` with signals held back until it is done: a signal
    raised inside a package's first import leaves it half-made in `sys.modules`, and every
    later import of it in the process fails (matplotlib: KeyError 'Rectangle:kwdoc', found
    by the fuzzer, whose worker runs many cases in one process, as a Python API user does).
    For the third-party packages nmcompare imports only when a step needs them."""
    with deferred_signals():
        return importlib.import_module(name)
