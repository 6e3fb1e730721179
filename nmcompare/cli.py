"""The `nmcompare` command line: `render` (and the commands later issues add).

Bad input never shows a traceback: every `UserError` is printed as one sentence on
stderr with exit status 2, and it is raised before any output file is touched.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from .config import MODES, load_config
from .errors import UserError

console = Console(stderr=True, highlight=False)
out_console = Console(highlight=False)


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


def cmd_render(args: argparse.Namespace) -> None:
    """Render every shading mode; write OUT/<name>.exr (all layers) and OUT/<name>.png."""
    from . import exr, outputs, preview
    from .render import render as render_modes

    config, out, spp = args.config, args.out, args.spp
    from .backend import load_mitsuba
    from .scene import prepare_objects

    cfg = load_config(config)
    mode_list = parse_modes(args.modes, config)
    if spp is not None and spp <= 0:
        raise UserError(f"--spp {spp} is not valid; use a positive number of samples per pixel.")
    objects = prepare_objects(cfg)  # reads and checks every mesh and texture first
    load_mitsuba(cfg.scene.render.variant)  # a missing LLVM or GPU is reported before any output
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nmcompare",
        description="Path-traced normal mapping with and without tangent space, side by side.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser(
        "render",
        help="render every shading mode of a scene",
        description="Render every shading mode; write OUT/<name>.exr (all layers) and "
        "OUT/<name>.png (modes side by side).",
    )
    p.add_argument("config", type=Path, help="scene YAML file")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out)")
    p.add_argument("--spp", type=int, help="samples per pixel (overrides the YAML)")
    p.add_argument("--modes", help=f"comma-separated subset of: {', '.join(MODES)}")
    p.set_defaults(run=cmd_render)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.run(args)
    except UserError as err:
        console.print(f"nmcompare: error: {err}", markup=False, soft_wrap=True)
        return err.exit_code
    except KeyboardInterrupt:
        console.print("nmcompare: interrupted; earlier outputs are untouched.", markup=False)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
