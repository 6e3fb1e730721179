"""`nmcompare validate`: a scene's tangent-space modes against the OpenGL raster reference;
a mesh file's own verdict; or a library of mesh files, one isolated process per asset."""

from __future__ import annotations

import argparse
import json
import os
import sys
import types
from pathlib import Path
from typing import TYPE_CHECKING

from rich.table import Table

from nmcompare.cli.common import (
    add_asset_arguments,
    add_command,
    check_tolerance,
    console,
    options_from,
    out_console,
    print_notes,
    start_backend,
)
from nmcompare.core.errors import cut

if TYPE_CHECKING:
    from nmcompare.checks.validate import ValidationReport

DEFAULT_TOLERANCE = 0.5  # degrees on the 99th percentile (`nmcompare.checks.validate`)
DEFAULT_TIMEOUT_S = 600.0  # seconds per asset of a library (`nmcompare.assets.library`)
STATS_HEAD = ["pixels", "mean°", "p95°", "p99°", "max°"]


def add_parser(sub) -> None:
    p = add_command(
        sub,
        "validate",
        run,
        "check tangent-space modes against the OpenGL raster reference",
        "Per-pixel angle between each tangent-space mode's shading normal and the raster "
        "reference's. Exit 0: every mode agrees; 1: some mode disagrees; 2: bad input.",
        paths=True,
    )
    add_library_arguments(p)
    p.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help=f"degrees allowed on the 99th percentile (default: {DEFAULT_TOLERANCE})",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument(
        "--verbose", action="store_true", help="print every UV island's figures and likely cause"
    )
    add_asset_arguments(p, views=True)


def add_library_arguments(parser) -> None:
    """validate's flags for a library (only used when it is given a folder, a glob, ...)."""
    group = parser.add_argument_group("a library (several paths, a folder or a glob)")
    group.add_argument("--jobs", type=int, help="assets validated at once (default: cores)")
    group.add_argument(
        "--dask", metavar="ADDRESS", help="run on a Dask scheduler (tcp://host:8786, or local)"
    )
    group.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help=f"seconds per asset before it is stopped (default: {DEFAULT_TIMEOUT_S:g})",
    )
    group.add_argument(
        "--memory-gib",
        type=float,
        help="resident memory per asset before it is stopped (default: 80%% of RAM / jobs)",
    )


def run(args: argparse.Namespace) -> int:
    """Check each tangent-space mode's normals against the OpenGL reference: a scene file,
    a mesh file (its own verdict), or a library of them."""

    from nmcompare.assets import library  # deferred: loaded when the command runs
    from nmcompare.assets.asset import is_asset  # deferred: as above

    check_tolerance(args.tolerance)
    if library.wants_library(args.config):  # several paths, a folder, a glob (library.py)
        return validate_library(args)
    args.config = args.config[0]
    if is_asset(args.config):  # a mesh file: its materials, views all around (asset.py)
        return validate_asset(args)
    return validate_scene(args)


def validate_scene(args: argparse.Namespace) -> int:
    """`validate scene.yaml`: the screen-space comparison with the raster reference."""
    from nmcompare.checks.validate import TANGENT_MODES, validate  # deferred: as in run
    from nmcompare.core import budget  # deferred: as above
    from nmcompare.io import exr, outputs  # deferred: as above
    from nmcompare.present import validation as report_mod  # deferred: as above
    from nmcompare.scene.config import load_config  # deferred: as above
    from nmcompare.scene.prepare import prepare_objects  # deferred: as above

    cfg = load_config(args.config)
    print_notes(cfg)
    objects = prepare_objects(cfg)
    # The modes validate() will compare: the scene's tangent-space modes, or all of them.
    modes = [m for m in cfg.scene.modes if m in TANGENT_MODES] or list(TANGENT_MODES)
    job = budget.estimate_job(cfg, modes, 1, objects, validate=True)
    budget.check_fits(job, str(cfg.path))  # before any output, as render does
    start_backend(cfg)
    out_dir = outputs.ensure_output_dir(args.out)
    name = cfg.scene.name
    files = [f"{name}.validate.exr", *(f"{name}.validate.{mode}.png" for mode in modes)]
    outputs.check_targets(out_dir, files)
    with outputs.output_lock(out_dir), outputs.OutputSet(out_dir) as outs:
        args.outputs = outs
        report = validate(cfg, objects, modes=modes, tolerance=args.tolerance)
        channels, meta = report_mod.validation_layers(report)
        meta.update(exr.provenance(cfg.path, out_dir))
        outs.stage(files[0], lambda temp: exr.save(temp, channels, meta))
        for mode, file in zip(report.modes, files[1:], strict=True):
            outs.stage(file, lambda temp, mode=mode: report_mod.save_heatmap(temp, report, mode))
        written = outs.commit()
    if args.json:
        print(report_mod.to_json(report))
    else:
        for item in terminal_report(report, verbose=args.verbose):
            if isinstance(item, str):
                out_console.print(item, markup=False, soft_wrap=True)
            else:
                out_console.print(item)
        for path in written:
            out_console.print(f"wrote {path}")
    if report.disagreeing:
        console.print(
            f"nmcompare: {', '.join(report.disagreeing)} disagree(s) with the raster reference "
            f"(p99 angle over {args.tolerance}°, no pixel compared, or a failed shading check).",
            markup=False,
            soft_wrap=True,
        )
    return report.exit_code


def validate_asset(args: argparse.Namespace) -> int:
    """`nmcompare validate model.glb`: one table of islands, the verdict, exit 1 if any
    island disagrees."""
    from nmcompare.assets.asset import MIN_ISLAND_PIXELS, validate_and_write  # deferred: as in run
    from nmcompare.present.validation import short_cause  # deferred: as above

    row, detail, written = validate_and_write(args.config, args.out, options_from(args), args)
    if args.json:
        print(json.dumps({**row, **detail}, indent=1))
        return int(row["verdict"] == "disagrees")
    islands = detail["islands"]
    modes = detail["modes"]

    def worst(r):
        return max((s["p99"] for s in r["modes"].values()), default=0.0)

    shown = sorted(islands, key=worst, reverse=True)
    left_out = 0
    if not args.verbose:
        wanted = [r for r in shown if r["status"] != "agrees"]
        left_out = max(0, len(wanted) - 20)
        shown = wanted[:20] or shown[:5]
    table = Table(title=f"{row['asset']}: {len(detail['views'])} views, per UV island")
    for column in ("part", "material", "island", "px", "area seen", "status"):
        table.add_column(column, justify="right" if column in ("px", "area seen") else "left")
    for mode in modes:
        table.add_column(f"{mode} p99", justify="right")
    table.add_column("likely cause")
    for r in shown:
        causes = {s["cause"] for s in r["modes"].values() if s["cause"]}
        table.add_row(
            r["part"],
            r["material"],
            f"{r['island']}{' (mirrored)' if r['mirrored'] else ''}",
            str(r["pixels"]),
            f"{100 * r['area_seen']:.0f}%",
            r["status"],
            *(f"{r['modes'][m]['p99']:.3f}" for m in modes),
            "; ".join(sorted(short_cause(c) for c in causes)),
        )
    out_console.print(table)
    if left_out:
        out_console.print(f"({left_out} more islands that do not agree; --verbose lists every one)")
    cov = row["coverage"]
    out_console.print(
        f"{row['asset']}: {row['verdict']}; {row['primitives']} primitive(s), "
        f"{row['islands']} island(s), {cov['islands_unchecked']} unchecked (fewer than "
        f"{MIN_ISLAND_PIXELS} px over all views); triangles seen {100 * cov['triangles']:.1f}%"
        + (
            f"; not checked (no normal map): {', '.join(row['not_checked'])}"
            if row["not_checked"]
            else ""
        )
        + f"; {row['seconds']:.1f} s",
        markup=False,
        soft_wrap=True,
    )
    for path in written:
        out_console.print(f"wrote {path}")
    return int(row["verdict"] == "disagrees")


def validate_library(args: argparse.Namespace) -> int:
    """`nmcompare validate PATH...` on a library: the table (or JSON Lines with --json)."""
    from nmcompare.assets import library  # deferred: as in run
    from nmcompare.assets.asset import check_options  # deferred: as above

    paths = list(args.config)
    library.check_limits(args.jobs, args.timeout, args.memory_gib)

    options = options_from(args)
    assets = library.discover(paths)  # bad paths are refused before anything is created
    # Flags wrong for every asset are a bad command line (exit 2), not one error row each;
    # --normal-convention applies to OBJ files only, so it is checked as for one.
    check_options(assets[0].path.with_suffix(".obj"), options)
    done: list[dict] = []
    status = console.status(f"validating {len(assets)} assets ...")
    # For main()'s sentence on a signal: OUT changes only when the whole run is committed.
    args.outputs = types.SimpleNamespace(out_dir=Path(args.out), committed=False)

    def progress(row: dict) -> None:
        done.append(row)
        status.update(f"validated {len(done)} of {len(assets)} assets (last: {row['asset']})")

    with status:
        rows = library.validate_library(
            paths,
            args.out,
            options,
            jobs=args.jobs,
            backend=args.dask,
            timeout_s=args.timeout,
            memory_gib=args.memory_gib,
            on_row=progress,
            on_commit=lambda: setattr(args.outputs, "committed", True),
        )
    used = min(args.jobs or os.cpu_count() or 1, max(1, len(rows)))  # as validate_library
    where = f"Dask {args.dask}" if args.dask else f"{used} job{'s' * (used != 1)}"
    title = f"{len(rows)} assets ({where})"
    shown = console if args.json else out_console  # --json: stdout holds only JSON Lines
    if args.json:
        sys.stdout.write("".join(json.dumps(row, sort_keys=True) + "\n" for row in rows))
    shown.print(library_table(rows, title))
    for line in errors(rows):
        shown.print(line, markup=False, soft_wrap=True)
    shown.print(f"wrote {Path(args.out) / library.JSONL_NAME} and one folder per asset")
    code = library.exit_code(rows)
    if code:
        bad = [row["asset"] for row in rows if row["verdict"] in ("disagrees", "error")]
        console.print(
            f"nmcompare: {len(bad)} of {len(rows)} assets disagree or failed: "
            f"{cut(', '.join(bad), 300)}.",
            markup=False,
            soft_wrap=True,
        )
    return code


# --- tables ---


def stats_row(name, s, tolerance) -> list[str]:
    return [
        name,
        str(s.pixels),
        f"{s.mean:.3f}",
        f"{s.p95:.3f}",
        f"{s.p99:.3f}",
        f"{s.max:.2f}",
        f"{100 * s.over:.2f}%",
    ]


def summary_table(report: ValidationReport) -> Table:
    """One row per mode: overall statistics and the verdict."""
    head = ["", *STATS_HEAD, f"> {report.tolerance}°"]
    summary = Table(
        title=f"{report.scene}: shading normal vs raster reference "
        f"(agrees when p99 <= {report.tolerance}°)"
    )
    for column in [*head, "policy px", "verdict"]:
        summary.add_column(column, justify="left" if column in ("", "verdict") else "right")
    for mode, r in report.modes.items():
        verdict = "[green]agrees[/green]" if r.agrees else "[red]DISAGREES[/red]"
        summary.add_row(
            *stats_row(mode, r.overall, report.tolerance), f"{100 * r.policy_share:.2f}%", verdict
        )
        if r.undefined_normals:
            summary.caption = (summary.caption or "") + (
                f"{mode}: {r.undefined_normals} px with an undefined (NaN) normal, "
                "counted as 180°. "
            )
    return summary


def island_tables(report: ValidationReport) -> list[Table]:
    """Per mode, every object and UV island (`--verbose`)."""
    tables = []
    for mode, r in report.modes.items():
        detail = Table(title=f"{mode}: per object and UV island")
        for column in ["", *STATS_HEAD, f"> {report.tolerance}°"]:
            detail.add_column(column, justify="left" if column == "" else "right")
        for name, s in {**r.per_object, **r.per_island}.items():
            detail.add_row(*stats_row(name, s, report.tolerance))
        tables.append(detail)
    return tables


def validation_tables(report: ValidationReport) -> list[Table]:
    """The summary, then every island of every mode."""
    return [summary_table(report), *island_tables(report)]


def worst_table(report: ValidationReport, mode: str) -> Table:
    from nmcompare.present.validation import short_cause, worst_islands  # deferred: as in run

    r = report.modes[mode]
    worst = worst_islands(r)
    table = Table(title=f"{mode}: worst {len(worst)} of {len(r.per_island)} UV islands, by p99")
    for column in ["island", *STATS_HEAD, f"> {report.tolerance}°", "likely cause"]:
        table.add_column(
            column, justify="left" if column in ("island", "likely cause") else "right"
        )
    for name, s in worst:
        table.add_row(*stats_row(name, s, report.tolerance), short_cause(r.diagnosis.get(name, "")))
    return table


def terminal_report(report: ValidationReport, verbose: bool = False) -> list[Table | str]:
    """What `validate` prints: per mode the verdict and statistics, disagreeing islands
    grouped by likely cause and the worst islands; `verbose` adds every island's row and
    cause. Strings are plain text (no markup)."""
    from nmcompare.present import validation as text  # deferred: as in run

    out: list[Table | str] = [summary_table(report)]
    for mode, r in report.modes.items():
        groups = text.cause_groups(r)
        if groups:
            total = sum(n for n, _, _ in groups)
            out.append(
                f"{mode}: {total} of {len(r.per_island)} UV islands disagree, by likely cause:"
            )
            out.extend(f"  {text.cause_line(*group)}" for group in groups)
        out.append(worst_table(report, mode))
    if verbose:
        out.extend(island_tables(report))
        lines = text.diagnosis_lines(report)
        if lines:
            out.append("likely cause, per disagreeing island:")
            out.extend(f"  {line}" for line in lines)
    out.append(text.shading_line(report))
    return out


def library_table(rows: list[dict], title: str) -> Table:
    """The summary: one line per asset, its worst island and that island's likely cause."""
    from nmcompare.present.validation import short_cause  # deferred: as in run

    colours = {"agrees": "green", "disagrees": "red", "unchecked": "yellow", "error": "red"}
    summary = Table(title=title)
    for column in ("asset", "primitives", "islands", "verdict", "worst island p99",
                   "likely cause", "coverage", "seconds"):  # fmt: skip
        right = column in ("primitives", "islands", "coverage", "seconds")
        summary.add_column(
            column,
            justify="right" if right else "left",
            overflow="fold",
            no_wrap=right or column == "verdict",  # text wraps rather than be cropped
        )
    for row in rows:
        colour = colours.get(row["verdict"], "white")
        worst = row.get("worst")
        summary.add_row(
            row["asset"],
            _count(row["primitives"]),
            _count(row["islands"]),
            f"[{colour}]{row['verdict']}[/{colour}]",
            _worst(worst) if worst else "-",
            _cause(row, short_cause),
            _coverage(row["coverage"]),
            f"{row['seconds']:.1f}",
        )
    return summary


def _count(value) -> str:
    return "-" if value is None else str(value)


def _worst(worst: dict) -> str:
    """primitive/island, its p99 angle, the mode it is worst in (the material: in the JSON)."""
    mode = f" {worst['mode']}" if worst.get("mode") else ""
    return f"{worst['primitive']}/{worst['island']} {worst['p99_deg']:.1f}°{mode}"


def _cause(row: dict, short_cause) -> str:
    if row["error"]:
        return "(see below)"
    if row.get("worst"):
        return short_cause(row["worst"]["cause"])
    missing = len(row.get("not_checked") or [])
    return f"no normal map on {missing}" if missing else "-"


def errors(rows: list[dict]) -> list[str]:
    """The error rows' sentences, for beneath the table."""
    return [f"{row['asset']}: {row['error']}" for row in rows if row["error"]]


def _coverage(coverage) -> str:
    if not coverage:
        return "-"
    text = f"{100 * coverage['triangles']:.0f}%"
    if coverage.get("islands_unchecked"):
        text += f", {coverage['islands_unchecked']} unseen"
    return text
