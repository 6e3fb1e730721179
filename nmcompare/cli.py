"""The `nmcompare` command line: `render` (and the commands later issues add).

Bad input never shows a traceback: every `UserError` is printed as one sentence on
stderr with exit status 2, and it is raised before any output file is touched.
SIGINT, SIGTERM and SIGHUP end a run alike: exit status 128 + the signal's number and one
sentence that says whether the output folder was left as it was or already updated (the
outputs are committed as a set, see `nmcompare.outputs`).
"""

from __future__ import annotations

import argparse
import math
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from . import budget, library, outputs
from .asset import add_arguments as add_asset_arguments
from .config import MAX_SPP, MODES, load_config
from .errors import UserError, cut
from .validate import DEFAULT_TOLERANCE

console = Console(stderr=True, highlight=False)
# Tables are read in logs too: never narrower than they need, even when not on a terminal.
out_console = Console(highlight=False, width=max(120, shutil.get_terminal_size().columns))


def parse_modes(text: str | None, config_path: Path) -> list[str] | None:
    from .modes import parse_list

    return None if text is None else parse_list(text, MODES, f" (for {config_path})")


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


class Interrupted(BaseException):
    """SIGINT, SIGTERM or SIGHUP: raised in the main thread by `on_signal`."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def on_signal(signum, frame) -> None:
    raise Interrupted(signum)


def cmd_render(args: argparse.Namespace) -> None:
    """Render every shading mode; write OUT/<name>.exr (all layers) and OUT/<name>.png."""
    from . import exr, outputs, preview
    from .asset import load_scene, options_from
    from .render import render as render_modes
    from .scene import prepare_objects

    config, spp = args.config, args.spp
    cfg = load_scene(config, options_from(args))  # a scene file or a mesh file
    print_notes(cfg)
    mode_list = parse_modes(args.modes, config)
    if spp is not None and not 0 < spp <= MAX_SPP:
        raise UserError(
            f"--spp {cut(spp, 40)} is not valid; use a number of samples per pixel from 1 to "
            f"{MAX_SPP}."
        )
    objects = prepare_objects(cfg)  # reads and checks every mesh and texture first
    start_backend(cfg)  # a missing LLVM or GPU is reported before any output
    out_dir = outputs.ensure_output_dir(args.out)
    name = cfg.scene.name
    files = [f"{name}.exr", f"{name}.png"]
    outputs.check_targets(out_dir, files)  # a folder in the way, before minutes of work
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
    with outputs.output_lock(out_dir), outputs.OutputSet(out_dir) as outs:
        args.outputs = outs  # main() tells from it whether a signal came after the commit
        try:
            result = render_modes(
                cfg,
                mode_list,
                spp,
                on_mode_start=started,
                on_mode_done=done,
                objects=objects,
                plan=args.plan,
            )
        finally:
            status.stop()
        channels, meta = exr.render_channels(result), exr.render_metadata(result, out_dir)
        outs.stage(files[0], lambda temp: exr.save(temp, channels, meta))
        outs.stage(files[1], lambda temp: preview.modes_preview(result).save(temp, "PNG"))
        written = outs.commit()
    table = Table(
        title=f"{name}: {result.spp} spp, plan {result.plan.name} "
        f"({result.plan.integrator}), max_depth {result.max_depth}"
    )
    geometry = any(image.geometry for image in result.modes.values())
    columns = ("mode", "seconds", "mean radiance", "non-finite px") + ("geometry",) * geometry
    for column in columns:
        table.add_column(column, justify="left" if column in ("mode", "geometry") else "right")
    for image in result.modes.values():
        finite = np.isfinite(image.radiance).all(-1)
        table.add_row(
            image.mode,
            f"{image.seconds:.3f}",
            f"{float(image.radiance[finite].mean()) if finite.any() else float('nan'):.4f}",
            str(int((~finite).sum())),
            *((image.geometry or "the mesh",) if geometry else ()),
        )
    out_console.print(table)
    out_console.print("\n".join(f"wrote {path}" for path in written))


def check_tolerance(tolerance: float) -> None:
    """Angles lie in [0, 180]: a tolerance outside (0, 180) decides nothing."""
    if not (math.isfinite(tolerance) and 0 < tolerance < 180):
        raise UserError(
            f"--tolerance {tolerance} is not valid; use a positive angle in degrees below 180."
        )


def cmd_plan(args: argparse.Namespace) -> None:
    """Print the effect plan's decisions for a scene, each with its reason."""
    from .asset import load_scene, options_from
    from .plan import make_plan
    from .scene import prepare_objects

    cfg = load_scene(args.config, options_from(args))  # a scene file or a mesh file
    mode_list = parse_modes(args.modes, args.config)
    plan = make_plan(cfg, prepare_objects(cfg), mode_list, args.plan)
    for line in plan.lines():
        out_console.print(line, markup=False, soft_wrap=True)


def cmd_validate(args: argparse.Namespace) -> int:
    """Check each tangent-space mode's normals against the OpenGL reference."""
    from . import exr, outputs
    from . import report as report_mod
    from .asset import cli_validate, is_asset
    from .scene import prepare_objects
    from .validate import TANGENT_MODES, validate

    check_tolerance(args.tolerance)
    if library.wants_library(args.config):  # several paths, a folder, a glob (library.py)
        return library.command(args, console, out_console)
    args.config = args.config[0]
    if is_asset(args.config):  # a mesh file: its materials, views all around (asset.py)
        return cli_validate(args, out_console)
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
        for item in report_mod.terminal_report(report, verbose=args.verbose):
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


def cmd_stress(args: argparse.Namespace) -> int:
    """Render the built-in hard cases in every mode; exit 1 on any NaN, Inf or negative."""
    from . import stress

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
    out_console.print(stress.table(report))
    for problem in report.problems:
        console.print(f"nmcompare: {problem}", markup=False, soft_wrap=True)
    out_console.print("\n".join(f"wrote {path}" for path in written))
    return report.exit_code


def cmd_furnace(args: argparse.Namespace) -> int:
    """White furnace per mode; exit 1 when a checked row misses its derived value."""
    from . import furnace
    from .modes import parse_list

    known = [m for m in MODES if any(row.mode == m for row in furnace.FURNACE_ROWS)]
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
    out_console.print(furnace.table(report))
    for problem in report.failures():
        console.print(f"nmcompare: {problem}", markup=False, soft_wrap=True)
    out_console.print("\n".join(f"wrote {path}" for path in written))
    return 1 if report.failures() else 0


def cmd_bench(args: argparse.Namespace) -> None:
    """Error against seconds for every mode and plan (see `nmcompare.bench`)."""
    from . import bench

    bench.command(args, console, out_console, parse_modes)


def cmd_report(args: argparse.Namespace) -> None:
    """Write DIR/index.html from the outputs in DIR (see `nmcompare.page`)."""
    from . import page

    path = page.build(args.dir)
    out_console.print(f"wrote {path} ({path.stat().st_size / 2**20:.2f} MiB)")
    if args.open:
        import webbrowser

        if not webbrowser.open(path.resolve().as_uri()):
            console.print(f"nmcompare: no browser found; open {path.resolve().as_uri()}")


PLAN_OPTION = {
    "choices": ("auto", "full"),
    "default": "auto",
    "help": "auto: simulate only what the scene calls for; full: Mitsuba's path, depth 8, "
    "independent sampler, every effect on (default: auto)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nmcompare",
        description="Path-traced normal mapping with and without tangent space, side by side.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, run, help, description, paths=False):
        """A subcommand taking a scene file and an output folder, as every one does."""
        p = sub.add_parser(name, help=help, description=description)
        if paths:  # validate: one scene or mesh file, or a library (library.wants_library)
            what = "scene YAML or mesh file; or several, a folder or a glob"
            p.add_argument("config", type=Path, nargs="+", metavar="PATH", help=what)
        else:
            what = "scene YAML file (render, validate: or a mesh file)"
            p.add_argument("config", type=Path, help=what)
        # A string, not a Path: Path('') is '.', and an empty --out must be refused.
        p.add_argument("--out", default="out", help="output folder (default: out)")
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
    p.add_argument("--plan", **PLAN_OPTION)
    add_asset_arguments(p, views=False)
    p = sub.add_parser(
        "plan",
        help="print what the effect plan simulates and why",
        description="Print every decision of the effect plan (visibility, depth, lights, "
        "modes, outputs, sampler) for a scene, each with its reason.",
    )
    p.add_argument("config", type=Path, help="scene YAML file")
    p.add_argument("--modes", help=f"comma-separated subset of: {', '.join(MODES)}")
    p.add_argument("--plan", **PLAN_OPTION)
    p.set_defaults(run=cmd_plan)
    p = command(
        "validate",
        cmd_validate,
        "check tangent-space modes against the OpenGL raster reference",
        "Per-pixel angle between each tangent-space mode's shading normal and the raster "
        "reference's. Exit 0: every mode agrees; 1: some mode disagrees; 2: bad input.",
        paths=True,
    )
    library.add_arguments(p)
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
    p = sub.add_parser(
        "stress",
        help="render built-in hard cases in every mode and check they stay finite",
        description="Render the built-in hard cases (grazing angles, extreme normal maps, "
        "scenes/hard, tiny distances, huge lights) in every mode; write OUT/stress.json and "
        "OUT/stress.png. Exit 0: every value finite and non-negative; 1: some are not.",
    )
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--quick", action="store_true", help="32x32 at 4 spp, no long run")
    p.add_argument("--modes", help=f"comma-separated subset of: {', '.join(MODES)}")
    p.set_defaults(run=cmd_stress)
    p = sub.add_parser(
        "furnace",
        help="white furnace: the energy each mode keeps, against its derived value",
        description="Render an albedo-1 cube in a constant environment of radiance 1 in every "
        "mode (a constant 60-degree tilt and the lab's brick map); write OUT/furnace.json and "
        "OUT/furnace.png. Exit 0: every checked row (the constant tilt) within its Student-t "
        "bound of its derived value; 1: some row is not.",
    )
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--quick", action="store_true", help="32x32 at 4 spp x 16 seeds")
    p.add_argument("--modes", help="comma-separated subset of the furnace's modes")
    p.set_defaults(run=cmd_furnace)
    p = command(
        "bench",
        cmd_bench,
        "error against seconds for every mode and plan",
        "Sweep spp (powers of 4, 1 to 1024; --quick: to 64 at a reduced size) with several "
        "seeds per point; write OUT/bench.csv, bench.json and bench.png; print equal-time and "
        "equal-error tables.",
    )
    p.add_argument("--modes", help=f"comma-separated subset of: {', '.join(MODES)}")
    p.add_argument("--plans", default="auto,full", help="comma-separated plans (default: both)")
    p.add_argument("--quick", action="store_true", help="spp to 64, image at most 128 px")
    p.add_argument("--cache", help="reference cache folder (default: the user's cache dir)")
    p.add_argument("--seeds", type=int, default=4, help="independent seeds per point (>= 4)")
    p = sub.add_parser(
        "report",
        help="write one HTML page comparing the outputs in a folder",
        description="Write DIR/index.html from the render, validate, bench, stress and "
        "assets.jsonl outputs in DIR: modes side by side, an A/B view with exposure and a "
        "pixel readout, heat maps and tables. It opens from disk with no server.",
    )
    p.add_argument("dir", type=Path, help="output folder of the other commands (their --out)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.set_defaults(run=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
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
