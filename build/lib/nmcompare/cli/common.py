"""What every command shares: the consoles, the signal that ends a run, the flags of a scene
or mesh file, and one-sentence checks of the numbers on the command line.

The CLI is the only part of nmcompare that knows argparse and rich. Modules of the package
are imported inside the functions that need them (`# deferred:`), so that `nmcompare
--help` and each command load only what they use.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from rich.console import Console

from nmcompare.core.errors import UserError, cut

console = Console(stderr=True, highlight=False)
# Tables are read in logs too: never narrower than they need, even when not on a terminal.
out_console = Console(highlight=False, width=max(120, shutil.get_terminal_size().columns))

PLAN_OPTION = {
    "choices": ("auto", "full"),
    "default": "auto",
    "help": "auto: simulate only what the scene calls for; full: Mitsuba's path, depth 8, "
    "independent sampler, every effect on (default: auto)",
}


class Interrupted(BaseException):
    """SIGINT, SIGTERM or SIGHUP: raised in the main thread by `on_signal`."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def on_signal(signum, frame) -> None:
    raise Interrupted(signum)


def mode_names() -> tuple[str, ...]:
    from nmcompare.modes import NAMES  # deferred: the registry imports every mode

    return NAMES


def parse_modes(text: str | None, config_path: Path) -> list[str] | None:
    """`--modes` as a list, or None when the flag is absent (the scene's list then)."""
    from nmcompare.modes import parse_list  # deferred: the registry imports every mode

    return None if text is None else parse_list(text, mode_names(), f" (for {config_path})")


def print_notes(cfg) -> None:
    """What the reader changed in the scene (constant lights summed into one, say)."""
    for note in cfg.notes:
        console.print(f"nmcompare: note: {note}", markup=False, soft_wrap=True)


def start_backend(cfg) -> None:
    """Import Mitsuba with the scene's variant; a missing GPU or LLVM names the scene file."""
    from nmcompare.core.backend import load_mitsuba  # deferred: imports Mitsuba

    try:
        load_mitsuba(cfg.scene.render.variant)
    except UserError as err:
        raise UserError(f"{cfg.path}: render.variant {cfg.scene.render.variant}: {err}") from None


def check_tolerance(tolerance: float) -> None:
    """Angles lie in [0, 180]: a tolerance outside (0, 180) decides nothing."""
    if not (math.isfinite(tolerance) and 0 < tolerance < 180):
        raise UserError(
            f"--tolerance {tolerance} is not valid; use a positive angle in degrees below 180."
        )


def check_spp(spp) -> None:
    """`--spp`: a whole number of samples per pixel in 1..MAX_SPP."""
    from nmcompare.scene.config import MAX_SPP  # deferred: the schema imports pydantic

    if spp is not None and not 0 < spp <= MAX_SPP:
        raise UserError(
            f"--spp {cut(spp, 40)} is not valid; use a number of samples per pixel from 1 to "
            f"{MAX_SPP}."
        )


def add_command(sub, name: str, run, help: str, description: str, paths: bool = False):
    """A subcommand taking a scene file (or, with `paths`, several) and an output folder."""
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


def add_modes_argument(p) -> None:
    p.add_argument("--modes", help=f"comma-separated subset of: {', '.join(mode_names())}")


def add_asset_arguments(parser, views: bool) -> None:
    """The asset flags of `render` and `validate` (they apply to mesh files only)."""
    if views:
        parser.add_argument(
            "--views",
            type=int,
            help="mesh files: number of views (default 14: the 8 diagonals, then the 6 axes)",
        )
    from nmcompare.core.tangents import METHODS  # deferred: numpy, only for the help text

    parser.add_argument(
        "--tangents",
        help=f"mesh files: {'|'.join((*METHODS, 'supplied'))} (default: supplied if the file "
        "has TANGENT, else mikktspace)",
    )
    parser.add_argument(
        "--normal-convention",
        help="OBJ files: opengl|directx for norm/map_Bump maps (default opengl)",
    )
    parser.add_argument(
        "--size", type=int, default=256, help="mesh files: pixels per side (default 256)"
    )


def options_from(args):
    """AssetOptions from a command's flags (those it lacks keep their defaults)."""
    from nmcompare.assets.asset import AssetOptions  # deferred: only mesh files need it
    from nmcompare.checks.validate import DEFAULT_TOLERANCE  # deferred: as above

    return AssetOptions(
        views=getattr(args, "views", None),
        tangents=getattr(args, "tangents", None),
        normal_convention=getattr(args, "normal_convention", None),
        tolerance=getattr(args, "tolerance", DEFAULT_TOLERANCE),
        size=getattr(args, "size", AssetOptions.size),
    )
