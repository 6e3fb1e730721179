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
import os
import signal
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


def hold_signals() -> Callable[[], None]:
    """`deferred_signals` begun now and ended by calling what it returns, for something
    that is made and then guarded by a `try`: a signal between the two would leave it
    behind. Call the release first thing inside the `try` (a held signal is raised there)."""
    block = deferred_signals()
    block.__enter__()
    return lambda: block.__exit__(None, None, None)
