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
import warnings
from importlib import import_module

from nmcompare import __version__
from nmcompare.cli.arguments import Parser
from nmcompare.cli.common import Interrupted, console, on_signal
from nmcompare.core.errors import UserError

COMMANDS = ("render", "validate", "plan", "stress", "furnace", "bench", "report")
PRELOAD = {
    "render": ("nmcompare.scene.config", "nmcompare.rendering.renderer",
               "nmcompare.present.render_files"),
    "validate": ("nmcompare.assets.library", "nmcompare.assets.asset",
                 "nmcompare.checks.validate", "nmcompare.present.validation"),
    "plan": ("nmcompare.scene.config", "nmcompare.rendering.plan"),
    "stress": ("nmcompare.checks.stress",),
    "furnace": ("nmcompare.checks.furnace",),
    "bench": ("nmcompare.checks.bench",),
    "report": ("nmcompare.present.page", "jinja2"),
}  # fmt: skip
"""What each command imports, loaded before it starts with signals held back: a signal
while pydantic builds the scene schema came out as pydantic's SchemaError, and one during
the imports before the handlers were set as a KeyboardInterrupt traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="nmcompare",
        description="Path-traced normal mapping with and without tangent space, side by side.",
    )
    parser.add_argument("--version", action="version", version=f"nmcompare {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        import_module(f"nmcompare.cli.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None, early: list[int] | None = None) -> int:
    """Run one command; `early`: signals recorded before this was called (`__main__`)."""
    from nmcompare.core.signals import catch_lost_signals, deferred_signals  # deferred: light
    from nmcompare.io import outputs  # deferred: loaded once a command runs

    handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    try:
        previous = {signum: signal.signal(signum, on_signal) for signum in handled}
    except ValueError:  # not the main thread: leave signals to the caller
        previous = {}
    try:
        try:
            if early:
                raise Interrupted(early[0])
            with deferred_signals():
                args = build_parser().parse_args(argv)
                for name in PRELOAD.get(args.command, ()):
                    import_module(name)
        except UserError as err:  # a bad command line: one sentence (`arguments.Parser`)
            console.print(f"nmcompare: error: {err}", markup=False, soft_wrap=True)
            return err.exit_code
        except (Interrupted, KeyboardInterrupt) as stop:
            console.print("nmcompare: interrupted.", markup=False, soft_wrap=True)
            return 128 + getattr(stop, "signum", signal.SIGINT)
        with catch_lost_signals():
            return _run(args, outputs)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _run(args, outputs) -> int:
    from nmcompare.core.signals import raise_lost_signal  # deferred: light

    outputs.forget_created_dirs()  # what an earlier in-process run created is not ours
    try:
        with quiet_numerics():
            code = args.run(args)
        raise_lost_signal()  # one Python swallowed after the last checkpoint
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
    except OSError as err:  # one the command did not foresee: still one sentence
        outputs.remove_created_dirs()
        where = f"{err.filename}: " if err.filename else ""
        console.print(
            f"nmcompare: error: {where}{err.strerror or type(err).__name__}; check the "
            "path, its permissions and the free space, or choose another --out.",
            markup=False,
            soft_wrap=True,
        )
        return 2
    return code or 0


class quiet_numerics:
    """numpy's floating-point warnings ("invalid value encountered ...") stay off the
    terminal: the code checks for non-finite values itself and says so in its sentences."""

    def __enter__(self):
        import numpy as np  # deferred: not needed for --help

        self.errstate = np.errstate(all="ignore")
        self.errstate.__enter__()
        self.warnings = warnings.catch_warnings()
        self.warnings.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)
        return self

    def __exit__(self, *exc):
        self.warnings.__exit__(*exc)
        self.errstate.__exit__(*exc)


if __name__ == "__main__":
    sys.exit(main())
