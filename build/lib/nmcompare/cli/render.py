"""`nmcompare render`: every shading mode of a scene (or mesh file), written as one EXR and
one PNG, committed together."""

from __future__ import annotations

import argparse

import numpy as np
from rich.table import Table

from nmcompare.cli.common import (
    PLAN_OPTION,
    add_asset_arguments,
    add_command,
    add_modes_argument,
    check_spp,
    console,
    options_from,
    out_console,
    parse_modes,
    print_notes,
    start_backend,
)


def add_parser(sub) -> None:
    p = add_command(
        sub,
        "render",
        run,
        "render every shading mode of a scene",
        "Render every shading mode; write OUT/<name>.exr (all layers) and OUT/<name>.png "
        "(modes side by side).",
    )
    p.add_argument("--spp", type=int, help="samples per pixel (overrides the YAML)")
    add_modes_argument(p)
    p.add_argument("--plan", **PLAN_OPTION)
    add_asset_arguments(p, views=False)


def run(args: argparse.Namespace) -> None:
    """Render every shading mode; write OUT/<name>.exr (all layers) and OUT/<name>.png."""
    from nmcompare.assets.asset import load_scene  # deferred: loaded when the command runs
    from nmcompare.io import outputs  # deferred: as above
    from nmcompare.present.render_files import stage_outputs  # deferred: as above
    from nmcompare.rendering.renderer import render as render_modes  # deferred: as above
    from nmcompare.scene.prepare import prepare_objects  # deferred: as above

    config, spp = args.config, args.spp
    cfg = load_scene(config, options_from(args))  # a scene file or a mesh file
    print_notes(cfg)
    mode_list = parse_modes(args.modes, config)
    check_spp(spp)
    objects = prepare_objects(cfg)  # reads and checks every mesh and texture first
    start_backend(cfg)  # a missing LLVM or GPU is reported before any output
    out_dir = outputs.ensure_output_dir(args.out)
    name = cfg.scene.name
    outputs.check_targets(out_dir, [f"{name}.exr", f"{name}.png"])  # before minutes of work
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
        stage_outputs(result, outs)
        written = outs.commit()
    out_console.print(table(result))
    out_console.print("\n".join(f"wrote {path}" for path in written))


def table(result) -> Table:
    """Per mode: seconds, mean radiance and non-finite pixels (and the geometry rendered)."""
    name = result.config.scene.name
    out = Table(
        title=f"{name}: {result.spp} spp, plan {result.plan.name} "
        f"({result.plan.integrator}), max_depth {result.max_depth}"
    )
    geometry = any(image.geometry for image in result.modes.values())
    columns = ("mode", "seconds", "mean radiance", "non-finite px") + ("geometry",) * geometry
    for column in columns:
        out.add_column(column, justify="left" if column in ("mode", "geometry") else "right")
    for image in result.modes.values():
        finite = np.isfinite(image.radiance).all(-1)
        out.add_row(
            image.mode,
            f"{image.seconds:.3f}",
            f"{float(image.radiance[finite].mean()) if finite.any() else float('nan'):.4f}",
            str(int((~finite).sum())),
            *((image.geometry or "the mesh",) if geometry else ()),
        )
    return out
