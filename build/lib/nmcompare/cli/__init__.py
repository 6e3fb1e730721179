"""The `nmcompare` command line: one module per command (`render`, `validate`, `plan`,
`stress`, `furnace`, `bench`, `report`), each with `add_parser(sub)` and `run(args)`.

Bad input never shows a traceback: every `UserError` is printed as one sentence on
stderr with exit status 2, and it is raised before any output file is touched.
SIGINT, SIGTERM and SIGHUP end a run alike: exit status 128 + the signal's number and one
sentence that says whether the output folder was left as it was or already updated (the
outputs are committed as a set, see `nmcompare.io.outputs`).
"""

from __future__ import annotations

import argparse
import signal
import sys
from importlib import import_module

from nmcompare import __version__
from nmcompare.cli.common import Interrupted, console, on_signal
from nmcompare.core.errors import UserError

COMMANDS = ("render", "validate", "plan", "stress", "furnace", "bench", "report")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nmcompare",
        description="Path-traced normal mapping with and without tangent space, side by side.",
    )
    parser.add_argument("--version", action="version", version=f"nmcompare {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        import_module(f"nmcompare.cli.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from nmcompare.io import outputs  # deferred: loaded once a command runs

    args = build_parser().parse_args(argv)
    handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    try:
        previous = {signum: signal.signal(signum, on_signal) for signum in handled}
    except ValueError:  # not the main thread: leave signals to the caller
        previous = {}
    outputs.forget_created_dirs()  # what an earlier in-process run created is not ours
    try:
        code = args.run(args)
    except UserError as err:
        outputs.remove_created_dirs()
        console.print(f"nmcompare: error: {err}", markup=False, soft_wrap=True)
        return err.exit_code
    except (Interrupted, KeyboardInterrupt) as stop:
        signum = getattr(stop, "signum", signal.SIGINT)
        outs = getattr(args, "outputs", None)
        if outs is not None and outs.committed:
            console.print(
                f"nmcompare: interrupted after {outs.out_dir} was updated.",
                markup=False,
                soft_wrap=True,
            )
        else:
            outputs.remove_created_dirs()
            folder = getattr(args, "out", None) or getattr(args, "dir", None)  # report: DIR
            console.print(
                "nmcompare: interrupted"
                + (f"; {folder} was left as it was." if folder is not None else "."),
                markup=False,
                soft_wrap=True,
            )
        return 128 + signum
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
