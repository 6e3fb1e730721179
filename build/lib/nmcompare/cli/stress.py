"""`nmcompare stress`: the built-in hard cases in every mode; exit 1 on any NaN, Inf or
negative value."""

from __future__ import annotations

import argparse

from rich.table import Table

from nmcompare.cli.common import add_modes_argument, console, out_console


def add_parser(sub) -> None:
    p = sub.add_parser(
        "stress",
        help="render built-in hard cases in every mode and check they stay finite",
        description="Render the built-in hard cases (grazing angles, extreme normal maps, "
        "the packaged hard scenes, tiny distances, huge lights) in every mode; write "
        "OUT/stress.json and OUT/stress.png. Exit 0: every value finite and non-negative; "
        "1: some are not.",
    )
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--quick", action="store_true", help="32x32 at 4 spp, no long run")
    add_modes_argument(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Render the built-in hard cases in every mode; exit 1 on any NaN, Inf or negative."""
    from nmcompare.checks import stress  # deferred: loaded when the command runs
    from nmcompare.io import outputs  # deferred: as above

    modes = stress.select_modes(args.modes, args.quick)
    out_dir = outputs.ensure_output_dir(args.out)
    outputs.check_targets(out_dir, stress.OUTPUT_FILES)
    with outputs.output_lock(out_dir), outputs.OutputSet(out_dir) as outs:
        args.outputs = outs
        with console.status("stress ...") as status:
            report = stress.run_stress(
                args.quick, modes, on_case=lambda c: status.update(f"stress: {c.name} done")
            )
        written = stress.write_outputs(report, outs)
    out_console.print(table(report))
    for problem in report.problems:
        console.print(f"nmcompare: {problem}", markup=False, soft_wrap=True)
    out_console.print("\n".join(f"wrote {path}" for path in written))
    return report.exit_code


def table(report) -> Table:
    """One row per case and mode: non-finite, negative and fringe figures, seconds."""
    out = Table(
        title=f"nmcompare stress{' --quick' if report.quick else ''}: {report.seconds:.0f} s"
    )
    for column in ("case", "mode", "NaN", "Inf", "neg", "fringe", "max", "max/bound", "s"):
        out.add_column(column, justify="left" if column in ("case", "mode") else "right")
    for case in report.cases:
        if case.refusal is not None:
            out.add_row(case.name, "refused when the scene is read", *[""] * 7, end_section=True)
            continue
        for k, f in enumerate(case.figures):
            out.add_row(
                case.name if k == 0 else "",
                f.mode + (f" (= {f.same_as})" if f.same_as else ""),
                str(f.nan),
                str(f.inf),
                str(f.negative),
                "-" if f.fringe is None else f"{f.fringe:.3f}",
                f"{f.max:.3g}",
                "-" if f.max_over_bound is None else f"{f.max_over_bound:.3f}",
                f"{f.seconds:.2f}",
                end_section=k == len(case.figures) - 1,
            )
    return out
