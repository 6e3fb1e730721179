"""Equal-time and equal-error tables of `nmcompare bench`, from measured points only.

A series (one mode under one plan) is a list of points, one per spp, each with its wall
seconds and its RMSE against the mode's reference, the reference's own noise subtracted
(`noise_subtracted`). A point is *resolved* when the reference's own RMSE is at most
`RESOLVE_SHARE` of the point's RMSE (`is_resolved`): below that the reference's noise,
not the series, decides the figure, so the point is left out of every table.

Nothing is extrapolated:

- **equal time**: a series' error at a given number of seconds is interpolated in log-log
  between its two resolved points around it, and is absent outside its measured range;
- **equal error**: the targets are the `full` series' own errors at `TARGET_SPPS` (where
  the sweep has them, else at its largest spp); the seconds a series needs to reach one
  are interpolated in log-log between the two resolved points that bracket it. A series
  already below the target at its first resolved point gets a bound, `<=` its seconds
  there; one that stays above it through its last resolved point says so, `>` its
  seconds there. The speed-up (full's seconds over the other plan's) carries the bound
  that follows from the two (`speedup`): `>=`, `>`, `<=`, `<`, or none at all (None)
  when both are bounds in the same direction.
"""

from __future__ import annotations

import math

import numpy as np

RESOLVE_SHARE = 0.5
"""A point is resolved when the reference's RMSE is at most this share of the point's
(noise-subtracted) RMSE: the reference's MSE is then at most a fifth of the MSE measured."""
TARGET_SPPS = (256, 1024)
"""The full series' spp whose errors are the equal-error targets (where swept)."""
FULL = "full"
BOUNDS = ("<=", ">")  # a series' seconds to a target: at most / more than the given figure


def noise_subtracted(mse_raw: float, reference_mse: float) -> float:
    """The MSE of an image against the truth, from its MSE against an independent
    reference of known own MSE: E[MSE(image, ref)] = MSE(image) + MSE(ref) (the cross term
    has mean zero when the two are independent and unbiased relative to each other)."""
    return max(0.0, float(mse_raw) - float(reference_mse))


def is_resolved(rmse: float | None, reference_rmse: float, share: float = RESOLVE_SHARE) -> bool:
    """Whether the reference, of RMSE `reference_rmse`, resolves an error of `rmse`."""
    return rmse is not None and rmse > 0 and reference_rmse <= share * rmse


def _resolved_key(key: str) -> str:
    return key.replace("rmse", "resolved")


def series(points, key: str = "rmse") -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{"mode/plan": (seconds, errors)} of each series' resolved points, in spp order."""
    rows: dict[str, list[tuple[int, float, float]]] = {}
    for p in points:
        if p.get(key) is None or not p.get(_resolved_key(key)):
            continue
        rows.setdefault(f"{p['mode']}/{p['plan']}", []).append((p["spp"], p["seconds"], p[key]))
    out = {}
    for label, items in rows.items():
        items.sort()
        out[label] = (np.array([s for _, s, _ in items]), np.array([e for _, _, e in items]))
    return out


def _log_interp(x0, x1, y0, y1, x) -> float:
    """y at x on the straight line through (x0, y0), (x1, y1) in log-log."""
    if x1 == x0:
        return float(math.sqrt(y0 * y1))
    frac = (math.log(x) - math.log(x0)) / (math.log(x1) - math.log(x0))
    return float(math.exp(math.log(y0) + frac * (math.log(y1) - math.log(y0))))


def error_at(x: np.ndarray, y: np.ndarray, seconds: float, rtol: float = 1e-9):
    """(error, mark) of a series at `seconds`: interpolated between the first two
    consecutive points (in spp order) whose seconds bracket it, mark ""; (None, "-")
    outside its measured seconds."""
    for k in range(len(x)):
        if abs(seconds - x[k]) <= rtol * x[k]:
            return float(y[k]), ""
    for k in range(1, len(x)):
        lo, hi = sorted((x[k - 1], x[k]))
        if lo < seconds < hi:
            return _log_interp(x[k - 1], x[k], y[k - 1], y[k], seconds), ""
    return None, "-"


def equal_time(points, key: str = "rmse", n: int = 5) -> dict:
    """Each series' error at `n` common seconds, log-spaced from the earliest first point
    to the latest last point of any series; a series has a figure only inside its own
    measured seconds."""
    curves = series(points, key)
    if not curves:
        return {"seconds": [], "errors": {}}
    lo = min(float(x.min()) for x, _ in curves.values())
    hi = max(float(x.max()) for x, _ in curves.values())
    grid = [float(t) for t in np.geomspace(lo, hi, n)] if hi > lo else [lo]
    errors = {label: [list(error_at(x, y, t)) for t in grid] for label, (x, y) in curves.items()}
    return {"seconds": grid, "errors": errors}


def seconds_to_reach(x: np.ndarray, y: np.ndarray, target: float):
    """(seconds, mark) for a series (in spp order) to reach `target`: interpolated in
    log-log between the first point at or below it and the point before (mark ""); the
    first point's seconds with "<=" when that point is already there; the last point's
    seconds with ">" when no point reaches it; (None, "-") for no point."""
    if len(x) == 0:
        return None, "-"
    below = np.nonzero(y <= target)[0]
    if not below.size:
        return float(x[-1]), ">"
    k = int(below[0])
    if k == 0:
        return float(x[0]), "<="
    return _log_interp(y[k - 1], y[k], x[k - 1], x[k], target), ""


def speedup(full, other):
    """(full's seconds / other's seconds, mark) from two `seconds_to_reach` results, the
    mark the bound that follows: exact ("") from two interpolated figures, ">=" when the
    other series is at most its seconds, "<" when it needs more, and so on; (None, "?")
    when both are bounds in the same direction (or a figure is missing)."""
    (fs, fm), (os_, om) = full, other
    if fs is None or os_ is None or os_ <= 0:
        return None, "?"
    ratio = fs / os_
    # full: "" exact, "<=" at most, ">" more than; the ratio grows with full, falls with other.
    marks = {
        ("", ""): "",
        ("", "<="): ">=",
        ("", ">"): "<",
        ("<=", ""): "<=",
        (">", ""): ">",
        (">", "<="): ">",
        ("<=", ">"): "<",
    }
    mark = marks.get((fm, om))
    return (float(ratio), mark) if mark is not None else (None, "?")


def target_spps(spps: list[int]) -> list[int]:
    """The spp of the full series whose errors are the targets: `TARGET_SPPS` where the
    sweep has them, else its largest spp (--quick)."""
    chosen = [s for s in TARGET_SPPS if s in spps]
    return chosen or [max(spps)]


def equal_error(points, spps: list[int], key: str = "rmse") -> dict | None:
    """Seconds per series to reach each mode's full-series targets, and the speed-ups.

    Returns {"targets": the full series' spp (the columns), "target_rmse": {mode: [error
    or None]}, "seconds": {"mode/plan": [[seconds, mark], ...]}, "speedup": {"mode/plan":
    [[x, mark], ...]} for every plan but full}, or None without a full series."""
    curves = series(points, key)
    modes = list(dict.fromkeys(p["mode"] for p in points))
    columns = target_spps(spps)
    if not any(f"{m}/{FULL}" in curves for m in modes):
        return None
    targets: dict[str, list] = {}
    seconds: dict[str, list] = {}
    speedups: dict[str, list] = {}
    for mode in modes:
        full_points = {
            p["spp"]: p
            for p in points
            if (p["mode"], p["plan"]) == (mode, FULL) and p.get(_resolved_key(key))
        }
        goals = [full_points[s][key] if s in full_points else None for s in columns]
        if all(g is None for g in goals):
            continue
        targets[mode] = goals
        labels = [label for label in curves if label.split("/")[0] == mode]
        for label in labels:
            x, y = curves[label]
            seconds[label] = [
                list(seconds_to_reach(x, y, g)) if g is not None else [None, "-"] for g in goals
            ]
        for label in labels:
            if label.endswith(f"/{FULL}"):
                continue
            full_cells = seconds[f"{mode}/{FULL}"]
            speedups[label] = [
                list(speedup(f, o)) for f, o in zip(full_cells, seconds[label], strict=True)
            ]
    return {"targets": columns, "target_rmse": targets, "seconds": seconds, "speedup": speedups}


def speedup_range(table: dict | None) -> list[dict]:
    """Per target column: the smallest and largest speed-up over the modes and the marks
    they carry (the README's "a-b x at full's N-spp error")."""
    if not table:
        return []
    out = []
    for i, spp in enumerate(table["targets"]):
        cells = [c[i] for c in table["speedup"].values() if c[i][0] is not None]
        if not cells:
            out.append({"spp": spp, "low": None, "high": None})
            continue
        low = min(cells, key=lambda c: c[0])
        high = max(cells, key=lambda c: c[0])
        out.append({"spp": spp, "low": low, "high": high})
    return out
