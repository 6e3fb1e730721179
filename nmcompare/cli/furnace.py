"""`nmcompare furnace`: the white furnace per mode; exit 1 when a checked row misses its
derived value."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from nmcompare.cli.common import console, out_console

if TYPE_CHECKING:
    from rich.table import Table


def add_parser(sub) -> None:
    p = sub.add_parser(
        "furnace",
        help="white furnace: the energy each mode keeps, against its derived value",
        description="Render an albedo-1 cube in a constant environment of radiance 1 in every "
        "mode (a constant 60-degree tilt and the lab's brick map); write OUT/furnace.json and "
        "OUT/furnace.png. Exit 0: every checked row (the constant tilt, and on the brick map "
        "the modes that keep energy 1 whatever the map) within its Student-t bound of its "
        "derived value; 1: some row is not.",
    )
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--quick", action="store_true", help="32x32 at 4 spp x 16 seeds")
    p.add_argument("--modes", help="comma-separated subset of the furnace's modes")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """White furnace per mode; exit 1 when a checked row misses its derived value."""
    from nmcompare.checks import furnace  # deferred: loaded when the command runs
    from nmcompare.io import outputs  # deferred: as above
    from nmcompare.modes import NAMES, parse_list  # deferred: as above

    known = [m for m in NAMES if any(row.mode == m for row in furnace.FURNACE_ROWS)]
    modes = None if args.modes is None else parse_list(args.modes, known, " (for furnace)")
    out_dir = outputs.ensure_output_dir(args.out)
    outputs.check_targets(out_dir, furnace.FURNACE_OUTPUTS)
    with outputs.output_lock(out_dir), outputs.OutputSet(out_dir) as outs:
        args.outputs = outs
        with console.status("furnace ...") as status:
            report = furnace.run_suite(
                args.quick,
                modes,
                on_row=lambda row: status.update(f"furnace: {row.case} {row.label} done"),
            )
        written = furnace.write_outputs(report, outs)
    out_console.print(table(report))
    for problem in report.failures():
        console.print(f"nmcompare: {problem}", markup=False, soft_wrap=True)
    out_console.print("\n".join(f"wrote {path}" for path in written))
    return 1 if report.failures() else 0


def table(report) -> Table:
    """One row per map and mode: the mean, its standard error and the expected value."""
    from rich.table import Table  # rich is imported when a table is drawn

    out = Table(
        title=f"nmcompare furnace{' --quick' if report.quick else ''}: {report.seconds:.0f} s"
    )
    for column in ("map", "mode", "mean", "± s.e.", "expected", "min", "max", "check"):
        out.add_column(column, justify="left" if column in ("map", "mode", "check") else "right")
    for row, fig, _ in report.rows:
        ok = report.passes(row, fig)
        out.add_row(
            row.case,
            row.label,
            f"{fig.mean:.4f}",
            f"{fig.se:.4f}",
            f"{fig.expected:.4f}",
            f"{fig.minimum:.3f}",
            f"{fig.maximum:.3f}",
            ("ok" if ok else "FAILS") if row.checked else "-",
        )
    return out
