"""The `nmcompare` command line: `render` (and the commands later issues add).

Bad input never shows a traceback: every `UserError` is printed as one sentence on
stderr with exit status 2, and it is raised before any output file is touched.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from .config import MODES, load_config
from .errors import UserError
from .validate import DEFAULT_TOLERANCE

console = Console(stderr=True, highlight=False)
# Tables are read in logs too: never narrower than they need, even when not on a terminal.
out_console = Console(highlight=False, width=max(120, shutil.get_terminal_size().columns))


def parse_modes(text: str | None, config_path: Path) -> list[str] | None:
    if text is None:
        return None
    modes = [m.strip() for m in text.split(",") if m.strip()]
    for mode in modes:
        if mode not in MODES:
            raise UserError(
                f"--modes: unknown mode '{mode}' (for {config_path}); "
                f"use a comma-separated list of {', '.join(MODES)}."
            )
    if not modes:
        raise UserError(f"--modes is empty; use a comma-separated list of {', '.join(MODES)}.")
    return list(dict.fromkeys(modes))


def print_notes(cfg) -> None:
    """What the reader changed in the scene (constant lights summed into one, say)."""
    for note in cfg.notes:
        console.print(f"nmcompare: note: {note}", markup=False, soft_wrap=True)


def start_backend(cfg) -> None:
    """Import Mitsuba with the scene's variant; a missing GPU or LLVM names the scene file."""
    from .backend import load_mitsuba

    try:
        load_mitsuba(cfg.scene.render.variant)
    except UserError as err:
        raise UserError(f"{cfg.path}: render.variant {cfg.scene.render.variant}: {err}") from None


def cmd_render(args: argparse.Namespace) -> None:
    """Render every shading mode; write OUT/<name>.exr (all layers) and OUT/<name>.png."""
    from . import exr, outputs, preview
    from .render import render as render_modes

    config, out, spp = args.config, args.out, args.spp
    from .scene import prepare_objects

    cfg = load_config(config)
    print_notes(cfg)
    mode_list = parse_modes(args.modes, config)
    if spp is not None and spp <= 0:
        raise UserError(f"--spp {spp} is not valid; use a positive number of samples per pixel.")
    objects = prepare_objects(cfg)  # reads and checks every mesh and texture first
    start_backend(cfg)  # a missing LLVM or GPU is reported before any output
    out_dir = outputs.ensure_output_dir(out)
    name = cfg.scene.name
    status = console.status("")

    def started(mode: str) -> None:
        status.update(f"rendering [bold]{mode}[/bold] ...")
        status.start()

    def done(image) -> None:
        status.stop()
        bad = int((~np.isfinite(image.radiance)).any(-1).sum())
        flag = f"  [red]{bad} NaN/Inf pixels[/red]" if bad else ""
        if image.nonfinite_normals:
            flag += (
                f"  [yellow]{image.nonfinite_normals} px with an undefined shading normal "
                "(NaN frame), written as 0[/yellow]"
            )
        console.print(f"  [green]done[/green] {image.mode:<11} {image.seconds:6.2f} s{flag}")

    console.print(f"[bold]{name}[/bold]: {config}")
    result = render_modes(
        cfg, mode_list, spp, on_mode_start=started, on_mode_done=done, objects=objects
    )
    exr_path = exr.write_layers(
        out_dir / f"{name}.exr", exr.render_channels(result), exr.render_metadata(result)
    )
    png_path = outputs.atomic_write(
        out_dir / f"{name}.png", lambda temp: preview.modes_preview(result).save(temp, "PNG")
    )
    table = Table(title=f"{name}: {result.spp} spp, max_depth {result.max_depth}")
    for column in ("mode", "seconds", "mean radiance", "non-finite px"):
        table.add_column(column, justify="left" if column == "mode" else "right")
    for image in result.modes.values():
        finite = np.isfinite(image.radiance).all(-1)
        table.add_row(
            image.mode,
            f"{image.seconds:.3f}",
            f"{float(image.radiance[finite].mean()) if finite.any() else float('nan'):.4f}",
            str(int((~finite).sum())),
        )
    out_console.print(table)
    out_console.print(f"wrote {exr_path}\nwrote {png_path}")


def cmd_validate(args: argparse.Namespace) -> int:
    """Check each tangent-space mode's normals against the OpenGL reference."""
    from . import report as report_mod
    from .outputs import ensure_output_dir
    from .scene import prepare_objects
    from .validate import validate

    if not args.tolerance > 0:
        raise UserError(
            f"--tolerance {args.tolerance} is not valid; use a positive angle in degrees."
        )
    cfg = load_config(args.config)
    print_notes(cfg)
    objects = prepare_objects(cfg)
    start_backend(cfg)
    out_dir = ensure_output_dir(args.out)
    report = validate(cfg, objects, tolerance=args.tolerance)
    name = cfg.scene.name
    written = [report_mod.write_validation_exr(out_dir / f"{name}.validate.exr", report)]
    for mode in report.modes:
        written.append(
            report_mod.write_heatmap(out_dir / f"{name}.validate.{mode}.png", report, mode)
        )
    if args.json:
        print(report_mod.to_json(report))
    else:
        for table in report_mod.validation_tables(report):
            out_console.print(table)
        lines = report_mod.diagnosis_lines(report)
        if lines:
            out_console.print("likely cause, per disagreeing island:")
            for line in lines:
                out_console.print(f"  {line}", markup=False, soft_wrap=True)
        out_console.print(report_mod.shading_line(report))
        for path in written:
            out_console.print(f"wrote {path}")
    if report.disagreeing:
        console.print(
            f"nmcompare: {', '.join(report.disagreeing)} disagree(s) with the raster reference "
            f"(p99 angle over {args.tolerance}°, no pixel compared, or a failed shading check).",
            markup=False,
        )
    return report.exit_code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nmcompare",
        description="Path-traced normal mapping with and without tangent space, side by side.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, run, help, description):
        """A subcommand taking a scene file and an output folder, as every one does."""
        p = sub.add_parser(name, help=help, description=description)
        p.add_argument("config", type=Path, help="scene YAML file")
        p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out)")
        p.set_defaults(run=run)
        return p

    p = command(
        "render",
        cmd_render,
        "render every shading mode of a scene",
        "Render every shading mode; write OUT/<name>.exr (all layers) and OUT/<name>.png "
        "(modes side by side).",
    )
    p.add_argument("--spp", type=int, help="samples per pixel (overrides the YAML)")
    p.add_argument("--modes", help=f"comma-separated subset of: {', '.join(MODES)}")
    p = command(
        "validate",
        cmd_validate,
        "check tangent-space modes against the OpenGL raster reference",
        "Per-pixel angle between each tangent-space mode's shading normal and the raster "
        "reference's. Exit 0: every mode agrees; 1: some mode disagrees; 2: bad input.",
    )
    p.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help=f"degrees allowed on the 99th percentile (default: {DEFAULT_TOLERANCE})",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code = args.run(args)
    except UserError as err:
        console.print(f"nmcompare: error: {err}", markup=False, soft_wrap=True)
        return err.exit_code
    except KeyboardInterrupt:
        console.print("nmcompare: interrupted; earlier outputs are untouched.", markup=False)
        return 130
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
