"""Asset checks that need no renderer: each runs per part and per UV island, in mesh and
texture space, on every triangle (and every texel an island covers), with no views.

    handedness   TANGENT w against the UV winding (module `handedness`)
    tangent      TANGENT against the UV direction dP/du (module `tangent`)
    mikktspace   information: TANGENT against MikkTSpace from the file's own data
    green        the map's green convention from its content (curl of the slope field)
    encoding     decoded texel lengths: sRGB curves, negative blue, the normal scale
    seams        the mapped normal's jump across UV seams with agreeing vertex normals

Each returns a `CheckResult` (module `result`): name, status, the figure with its unit, the
tolerance, a fix sentence and one row per island (per island pair for seams), all plain JSON
types (`to_json`). Tolerances are named constants in each check's module, with the
measurements (Khronos glTF samples, facts.md) their numbers come from.

Statuses: `fail` is an error in the file; `pass` is checked and right; `undecided` means the
content cannot tell (a green convention from a flat or noise-like map, a seam a few texels
long) and is not an error; `info` is a figure for renderer compatibility (`mikktspace`), never
an error; `not applicable` means there is nothing to check (no TANGENT, no normal map).

Texture-space checks (green, encoding, seams' lookups) read the texels each island covers,
drawn by OpenGL on the map's own grid (`texel_raster`, all texels: the curl needs 2x2 blocks,
so a sampled grid would not do). `load_parts` reads a mesh file through nmcompare's readers;
`run_checks` runs the checks on one part; `check_asset` does both for a file.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from nmcompare.checks.asset import encoding, green, handedness, seams, tangent
from nmcompare.checks.asset.load import load_parts
from nmcompare.checks.asset.part import CheckPart
from nmcompare.checks.asset.result import (
    FAIL,
    INFO,
    NOT_APPLICABLE,
    PASS,
    UNDECIDED,
    CheckResult,
    Row,
    worst_status,
)  # fmt: skip

CHECKS = {
    handedness.NAME: handedness.check,
    tangent.NAME: tangent.check,
    tangent.MIKK_NAME: tangent.check_mikktspace,
    green.NAME: green.check,
    encoding.NAME: encoding.check,
    seams.NAME: seams.check,
}

__all__ = [
    "CHECKS", "FAIL", "INFO", "NOT_APPLICABLE", "PASS", "UNDECIDED", "AssetChecks",
    "CheckPart", "CheckResult", "Row", "check_asset", "load_parts", "run_checks",
]  # fmt: skip


def run_checks(part: CheckPart, names=None, seconds: dict | None = None) -> list[CheckResult]:
    """The named checks (default: all, in `CHECKS` order) on one part; `seconds` (a dict)
    collects each check's time, the shared geometry (islands) under "islands"."""
    out = []
    timed = seconds if seconds is not None else {}
    start = time.perf_counter()
    _ = part.geometry.islands
    timed["islands"] = timed.get("islands", 0.0) + time.perf_counter() - start
    for name in names or CHECKS:
        start = time.perf_counter()
        out.append(CHECKS[name](part))
        timed[name] = timed.get(name, 0.0) + time.perf_counter() - start
    return out


@dataclass
class AssetChecks:
    asset: str
    results: list[CheckResult]
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return worst_status(r.status for r in self.results if r.status != INFO)

    @property
    def failed(self) -> list[CheckResult]:
        return [r for r in self.results if r.status == FAIL]

    def to_json(self) -> dict:
        return {
            "asset": self.asset,
            "status": self.status,
            "checks": [r.to_json() for r in self.results],
            "seconds": self.seconds,
        }


def check_asset(
    path, normal_convention: str | None = None, names=None, keep: list | None = None
) -> AssetChecks:
    """Every part of a mesh file through the checks; `keep` (a list) receives each part
    with its results, (CheckPart, [CheckResult]), for pictures drawn from them."""
    seconds: dict[str, float] = {}
    start = time.perf_counter()
    parts = load_parts(path, normal_convention)
    seconds["load"] = time.perf_counter() - start
    results = []
    for part in parts:
        own = run_checks(part, names, seconds)
        results += own
        if keep is not None:
            keep.append((part, own))
    return AssetChecks(str(path), results, seconds)
