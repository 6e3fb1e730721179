"""`nmcompare report DIR`: one HTML page from the outputs in DIR."""

from __future__ import annotations

import argparse
from pathlib import Path

from nmcompare.cli.common import console, out_console


def add_parser(sub) -> None:
    p = sub.add_parser(
        "report",
        help="write one HTML page comparing the outputs in a folder",
        description="Write DIR/index.html from the render, validate, bench, stress and "
        "assets.jsonl outputs in DIR: modes side by side, an A/B view with exposure and a "
        "pixel readout, heat maps and tables. It opens from disk with no server.",
    )
    p.add_argument("dir", type=Path, help="output folder of the other commands (their --out)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    """Write DIR/index.html from the outputs in DIR (see `nmcompare.present.page`)."""
    import webbrowser

    from nmcompare.present import page  # deferred: loaded when the command runs

    path = page.build(args.dir)
    out_console.print(f"wrote {path} ({path.stat().st_size / 2**20:.2f} MiB)")
    if args.open and not webbrowser.open(path.resolve().as_uri()):
        console.print(f"nmcompare: no browser found; open {path.resolve().as_uri()}")
