"""`nmcompare bench`: error against seconds for every mode and plan, with a progress bar
and the equal-time and equal-error tables (`nmcompare.checks.bench` does the work)."""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

from nmcompare.cli.arguments import MAX_SEEDS, whole
from nmcompare.cli.common import add_command, add_modes_argument, console, out_console, parse_modes
from nmcompare.core.errors import UserError

TOO_FEW_SEEDS = "too few to estimate variance and bias"

if TYPE_CHECKING:
    from rich.table import Table


def add_parser(sub) -> None:
    p = add_command(
        sub,
        "bench",
        run,
        "error against seconds for every mode and plan",
        "Sweep spp (powers of 4, 1 to 1024; --quick: to 64 at a reduced size) with several "
        "seeds per point; write OUT/bench.csv, bench.json and bench.png; print equal-time and "
        "equal-error tables.",
    )
    add_modes_argument(p)
    p.add_argument("--plans", default="auto,full", help="comma-separated plans (default: both)")
    p.add_argument("--quick", action="store_true", help="spp to 64, image at most 128 px")
    p.add_argument(
        "--size",
        type=int,
        help="image size: this many pixels on the longer side (never enlarged; with the "
        "full spp sweep unless --quick)",
    )
    p.add_argument("--cache", help="reference cache folder (default: the user's cache dir)")
    p.add_argument(
        "--seeds",
        type=whole("--seeds", "seeds per point", 4, MAX_SEEDS, below=TOO_FEW_SEEDS),
        default=4,
        help=f"independent seeds per point (4 to {MAX_SEEDS})",
    )


def run(args: argparse.Namespace) -> None:
    """`nmcompare bench`: parse, run with a progress bar, write, print."""
    from nmcompare.checks import bench  # deferred: loaded when the command runs
    from nmcompare.io import outputs  # deferred: loaded when the command runs
    from nmcompare.scene.config import load_config  # deferred: as above
    from nmcompare.scene.prepare import prepare_objects  # deferred: as above

    cfg = load_config(args.config)
    mode_list = parse_modes(args.modes, args.config)
    plans = parse_plans(args.plans)
    if args.seeds < bench.MIN_SEEDS:
        raise UserError(
            f"--seeds {args.seeds} is too few to estimate variance and bias; use at least "
            f"{bench.MIN_SEEDS}."
        )
    cache = bench.ReferenceCache(args.cache)
    cache.check()
    if args.size is not None and not 1 <= args.size <= 16384:
        raise UserError(f"--size {args.size} is not a pixel count from 1 to 16384.")
    objects = prepare_objects(bench.bench_config(cfg, args.quick, args.size))
    out_dir = outputs.ensure_output_dir(args.out)
    outputs.check_targets(out_dir, list(bench.OUTPUT_FILES))
    start = time.perf_counter()
    with outputs.output_lock(out_dir), outputs.OutputSet(out_dir) as outs:
        args.outputs = outs
        with RichProgress(console) as progress:
            result = bench.run_bench(
                cfg, mode_list, plans, args.quick, args.seeds, cache, progress,
                objects=objects, size=args.size,
            )  # fmt: skip
        written = bench.write_outputs(outs, result)
    w, h = result.header["size"]
    out_console.print(
        f"{cfg.path.name}: {w}x{h}{' (--quick size)' if args.quick and not args.size else ''}, spp "
        f"{result.header['spps'][0]}..{result.header['spps'][-1]}, {args.seeds} seeds, "
        f"{time.perf_counter() - start:.1f} s in all",
        markup=False,
    )
    for what, why in result.skipped.items():
        label = "error (b) against the truth" if what == "truth" else what
        out_console.print(f"skipped {label}: {why}", markup=False, soft_wrap=True)
    for table in terminal_tables(result):
        out_console.print(table)
    for r in result.references:
        if not r["ok"]:
            out_console.print(
                f"warning: reference {r['mode']}/{r['plan']} (own RMSE {_fmt(r['rmse'])}, "
                f"{r['spp']} spp) resolves {r['resolved'][0]} of the {r['resolved'][1]} points "
                f"measured against it (a point needs its error at least "
                f"1/{bench.equal_error.RESOLVE_SHARE:g} x the reference's): the full series' "
                "own points, or a whole series, are left out of the tables.",
                markup=False,
                soft_wrap=True,
            )
    out_console.print("\n".join(f"wrote {p}" for p in written), markup=False)


def _fmt(value, digits=3) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def _cell(value, mark, digits=3) -> str:
    """A table figure with its bound mark; "-" where there is none."""
    if value is None:
        return "-" if mark in ("", "-", None) else mark
    return f"{mark if mark not in ('', '-') else ''}{_fmt(value, digits)}"


def _shared(labels: list[str]) -> str:
    return ", ".join(labels) if len(labels) <= 3 else f"all {len(labels)} series"


def terminal_tables(result) -> list:
    """rich Tables: equal time, equal error with the speed-ups (against each mode's full
    reference and against the truth), references, tangents."""
    from rich.table import Table  # rich is imported when a table is drawn

    from nmcompare.checks.equal_error import RESOLVE_SHARE  # deferred: loaded when the command runs

    out = []
    for suffix, what in (
        ("", "against the mode's full reference"),
        ("_truth", "against the truth"),
    ):
        et = result.tables.get(f"equal_time{suffix}")
        if not et:
            continue
        t = Table(
            title=f"equal time: RMSE {what} (interpolated between resolved points; "
            "- outside a series' measured seconds)"
        )
        t.add_column("mode/plan")
        for s in et["seconds"]:
            t.add_column(f"{s:.3g} s", justify="right")
        for label, errors in et["errors"].items():
            t.add_row(label, *(_cell(e, m) for e, m in errors))
        out.append(t)
        ee = result.tables.get(f"equal_error{suffix}")
        if not ee:
            continue
        t = Table(
            title=f"equal error: seconds to reach full's own RMSE {what} at N spp "
            "(<= reached at the first resolved point, > not reached by the last)"
        )
        t.add_column("mode/plan")
        for spp in ee["targets"]:
            t.add_column(f"N = {spp}: RMSE", justify="right")
            t.add_column("seconds", justify="right")
            t.add_column("full / this", justify="right")
        for label, cells in ee["seconds"].items():
            mode = label.split("/")[0]
            goals = ee["target_rmse"].get(mode, [None] * len(cells))
            ups = ee["speedup"].get(label)
            row = []
            for i, (s, m) in enumerate(cells):
                up = _cell(*ups[i], digits=3) if ups else ""
                row += [_fmt(goals[i]), _cell(s, m), up]
            t.add_row(label, *row)
        out.append(t)
    if result.truth_lights.get("rows"):
        out.append(truth_lights_table(result.truth_lights))
    t = Table(
        title=f"references: one per mode, independent; a point counts where the reference's "
        f"RMSE is at most {RESOLVE_SHARE} of its error"
    )
    columns = ("reference", "shared by", "spp", "own RMSE", "predicted", "smallest error",
               "ratio", "points resolved", "cached")  # fmt: skip
    for col in columns:
        t.add_column(col, justify="left" if col in ("reference", "shared by") else "right")
    for r in result.references:
        t.add_row(
            f"{r['mode']}/{r['plan']}", _shared(r["shared_by"]), str(r["spp"]),
            _fmt(r["rmse"]), _fmt(r["predicted_rmse"]), _fmt(r["smallest_error"]),
            _fmt(r["ratio"], 2), f"{r['resolved'][0]} of {r['resolved'][1]}",
            "yes" if r["cached"] else "no",
        )  # fmt: skip
    out.append(t)
    tan = result.tangents
    if tan:
        t = Table(title=f"tangent cost: seconds on {tan['triangles']} triangles")
        for method in tan["seconds"]:
            t.add_column(method, justify="right")
        if tan["seconds"]:
            t.add_row(*(f"{s:.3f}" for s in tan["seconds"].values()))
        out.append(t)
        t = Table(title="tangent error against mikktspace (degrees, per corner)")
        for col in ("mesh", "method", "mean", "p99", "max", "sign flipped"):
            t.add_column(col, justify="left" if col in ("mesh", "method") else "right")
        for a in tan["angles"]:
            t.add_row(
                a["mesh"], a["method"], _fmt(a["mean_deg"]), _fmt(a["p99_deg"]),
                _fmt(a["max_deg"]), _fmt(a["sign"], 2),
            )  # fmt: skip
        out.append(t)
    return out


class RichProgress:
    """A rich progress bar over the sweep's samples, with the time left (the interface of
    `nmcompare.checks.bench.Progress`)."""

    def __init__(self, console):
        from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
        from rich.progress import Progress as Bar

        self.console = console
        self.bar = Bar(
            TextColumn("{task.description:<28}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TimeElapsedColumn(),
            TextColumn("left"),
            TimeRemainingColumn(),
            console=console.real() if hasattr(console, "real") else console,
            transient=True,
        )
        self.task = self.bar.add_task("bench", total=0)

    def __enter__(self):
        self.bar.start()
        return self

    def __exit__(self, *exc):
        self.bar.stop()

    def add(self, units: float) -> None:
        total = self.bar.tasks[0].total or 0
        self.bar.update(self.task, total=max(1.0, total + units))

    def advance(self, units: float, text: str = "") -> None:
        self.bar.update(self.task, advance=units, description=text or "bench")

    def log(self, text: str) -> None:
        self.bar.console.print(text, markup=False, highlight=False, soft_wrap=True)


def parse_plans(text: str) -> tuple[str, ...]:
    """`--plans a,b`: each one of the effect plans, each once."""
    from nmcompare.rendering.plan import PLANS  # deferred: loaded when the command runs

    plans = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [p for p in plans if p not in PLANS]
    if bad or not plans or len(set(plans)) != len(plans):
        raise UserError(
            f"--plans {text!r} is not valid; use a comma-separated list of {', '.join(PLANS)}, "
            "each once."
        )
    return plans


def truth_lights_table(data) -> Table:
    """Each mode against the relief, one light per visible face (`checks.truth_lights`)."""
    from rich.table import Table  # rich is imported when a table is drawn

    from nmcompare.checks.truth_lights import cells  # deferred: loaded when the command runs

    w, h = data["size"]
    t = Table(
        title=f"against the relief, one light per face: RMSE / mean ratio ({w}x{h}, "
        f"{data['spp']} spp; * closest)"
    )
    header, lines = cells(data)
    for col in header:
        t.add_column(col, justify="left" if col in ("light", "face") else "right")
    for row in lines:
        t.add_row(*row)
    return t
