"""`python -m nmcompare` and the `nmcompare` command (pyproject's entry point: `run`).

SIGINT, SIGTERM and SIGHUP are recorded from this module's first lines, before the CLI's
own imports: one sent while the interpreter loads nmcompare still ends the run with exit
status 128 + its number and one sentence (`nmcompare.cli.main`), not a KeyboardInterrupt
traceback or a silent death.
"""

import signal
import sys

_EARLY: list[int] = []
for _signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
    signal.signal(_signum, lambda signum, frame: _EARLY.append(signum))


def run() -> int:
    from nmcompare.cli import main  # deferred: after the handlers above are set

    return main(early=_EARLY)


if __name__ == "__main__":
    sys.exit(run())
