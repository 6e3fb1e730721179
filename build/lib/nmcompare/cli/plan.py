"""`nmcompare plan`: what the effect plan simulates for a scene, and why."""

from __future__ import annotations

import argparse
from pathlib import Path

from nmcompare.cli.common import (
    PLAN_OPTION,
    add_modes_argument,
    options_from,
    out_console,
    parse_modes,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "plan",
        help="print what the effect plan simulates and why",
        description="Print every decision of the effect plan (visibility, depth, lights, "
        "modes, outputs, sampler) for a scene, each with its reason.",
    )
    p.add_argument("config", type=Path, help="scene YAML file")
    add_modes_argument(p)
    p.add_argument("--plan", **PLAN_OPTION)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    """Print the effect plan's decisions for a scene, each with its reason."""
    from nmcompare.assets.asset import load_scene  # deferred: loaded when the command runs
    from nmcompare.rendering.plan import make_plan  # deferred: as above
    from nmcompare.scene.prepare import prepare_objects  # deferred: as above

    cfg = load_scene(args.config, options_from(args))  # a scene file or a mesh file
    mode_list = parse_modes(args.modes, args.config)
    plan = make_plan(cfg, prepare_objects(cfg), mode_list, args.plan)
    for line in plan.lines():
        out_console.print(line, markup=False, soft_wrap=True)
