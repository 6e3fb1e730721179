"""The asset sections of the report page, as plain data: one asset's verdict (its check
cards, the renderer compatibility table, its UV pictures; `asset_report`) and a library's
table (`library_rows`).

Kept apart from `page.py`, which reads the files (the JSON, the views' EXR) and packs the
pixels: the functions here take what was read and return what the template shows. Units
are the terminal's (`nmcompare validate`): shares as whole percentages, seconds to a tenth,
angles in degrees. Each figure shown carries where it came from (`data-src`, an RFC 6901
`data-path` into that JSON, `data-value`), as every table of the page does, and `data-unit`
where the text is scaled ("%": the value times 100).
"""

from __future__ import annotations

import math

from nmcompare.assets.uv_maps import BACKGROUND, OUTLINE, OVERALL, STATUS_COLOURS, STATUS_ORDER
from nmcompare.checks.asset import CHECKS, FAIL, INFO, NOT_APPLICABLE, PASS, UNDECIDED

CHECK_TITLES = {
    "handedness": "Handedness: TANGENT w against the UV winding",
    "tangent": "Tangent: TANGENT against the UV direction",
    "mikktspace": "MikkTSpace: TANGENT against a recomputed MikkTSpace (information)",
    "green": "Green channel: the map's convention from its content",
    "encoding": "Encoding: decoded texel lengths",
    "seams": "Seams: the mapped normal across UV seams",
}
STATUS_WORDS = {
    FAIL: "fails",
    UNDECIDED: "undecided",
    PASS: "passes",
    INFO: "information",
    NOT_APPLICABLE: "not applicable",
}
SEVERITY = {s: k for k, s in enumerate(reversed(STATUS_ORDER))}  # fail 0 ... n/a 4
VERDICT_ORDER = {"wrong": 0, "error": 1, "right": 2}
"""Sort key of a library row's verdict: failing assets first."""
MAX_ROWS = 200
"""Island rows listed per check and part (failing ones first); the JSON holds them all."""
MAX_NAMED = 5
"""Failing islands named per check in a card's sentence (as on the terminal)."""
MAX_LISTED = 12
"""Failing islands listed per part in a card and under a UV picture (the JSON has all)."""


# ---------------------------------------------------------------- cells and units
def pointer(*parts) -> str:
    return "".join("/" + str(p).replace("~", "~0").replace("/", "~1") for p in parts)


def percent(share) -> str:
    """A share as the terminal prints it: '98%'."""
    return "-" if share is None else f"{100 * share:.0f}%"


def seconds_text(value) -> str:
    return "-" if value is None else f"{value:.1f}"


def short(value) -> str:
    """A figure in 4 significant digits, as the page's other tables."""
    if value is None:
        return "-"
    if isinstance(value, bool) or isinstance(value, int):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return f"{value:.4g}"


def figure(
    value, src: str, path: str, text: str | None = None, unit: str = "", step: float = 0.0
) -> dict:
    """A cell holding a figure from JSON `src` at `path`; `text` as shown (default: 4
    significant digits), `unit` "%" when the text is the value times 100, `step` the
    rounding of the text (1 for a whole percentage, 0.1 for seconds to a tenth)."""
    if value is None or isinstance(value, bool) or not isinstance(value, int | float):
        return {"text": text or "-"}
    return {
        "text": short(value) if text is None else text,
        "value": repr(value),
        "src": src,
        "path": path,
        "mark": "",
        "unit": unit,
        "step": step,
    }


def island_name(island, mirrored=None) -> str:
    """'island 3', 'islands 3/7' (a seam's pair), with '(mirrored)' where it is."""
    if isinstance(island, list | tuple):
        name = "islands " + "/".join(map(str, island))
        if isinstance(mirrored, list | tuple) and any(mirrored):
            name += " (" + "/".join("mirrored" if m else "not" for m in mirrored) + ")"
        return name
    if island is None or island == -1:
        return "the whole map"
    return f"island {island}" + (" (mirrored)" if mirrored is True else "")


def island_group(part: str, names: list[str]) -> dict:
    """Failing islands of one part, the first `MAX_LISTED` named, how many more."""
    return {"part": part, "islands": names[:MAX_LISTED], "more": max(0, len(names) - MAX_LISTED),
            "count": len(names)}  # fmt: skip


def island_list(islands: list) -> str:
    """'islands 3, 7, 9 (12 more islands)', as the terminal names them."""
    names = ["/".join(map(str, i)) if isinstance(i, list) else str(i) for i in islands]
    text = ("island " if len(names) == 1 else "islands ") + ", ".join(names[:MAX_NAMED])
    if len(names) > MAX_NAMED:
        text += f" ({len(names) - MAX_NAMED} more islands)"
    return text


# ---------------------------------------------------------------- one asset
def summary_line(row: dict) -> str:
    """The terminal's verdict line (`nmcompare validate`), word for word."""
    cov = row.get("coverage") or {}
    text = (
        f"{row['verdict']}: {len(row.get('failed') or [])} check(s) failed; "
        f"{row.get('primitives')} part(s), {row.get('islands')} UV island(s), "
        f"{percent(cov.get('triangles_checked'))} of triangles checked"
    )
    if cov.get("triangles_seen") is not None:
        text += f", {100 * cov['triangles_seen']:.1f}% seen in the views"
    if row.get("not_checked"):
        text += f"; no normal map: {', '.join(map(str, row['not_checked']))}"
    return text + f"; {seconds_text(row.get('seconds'))} s"


def fix_lines(row: dict) -> list[dict]:
    """One entry per failed check and per named renderer off: where, and what to do."""
    out = []
    for f in row.get("failed") or []:
        where = f"{f['part']}, {island_list(f['islands'])}" if f.get("islands") else f["part"]
        out.append({"check": f["check"], "where": where, "text": f.get("fix") or f["message"]})
    for name in row.get("renderers_off") or []:
        r = row["renderers"][name]
        out.append(
            {
                "check": f"renderer {name}",
                "where": f"{r['islands_visibly_off']} of {r['islands']} islands",
                "text": f"would shade visibly off (worst p99 {r['worst_p99_deg']:.1f}°): "
                f"{r['fix']}",
            }
        )
    return out


def row_values(values: dict) -> str:
    """A row's other figures as 'name value' pairs."""
    out = []
    for key, value in (values or {}).items():
        if isinstance(value, float):
            value = short(value)
        out.append(f"{key.replace('_', ' ')} {value}")
    return ", ".join(out)


def cards(doc: dict, src: str) -> list[dict]:
    """One card per check: its worst part's status and figure, the fix, the failing
    islands, and (folded) every part and island."""
    by_name: dict[str, list[tuple[int, dict]]] = {name: [] for name in CHECKS}
    for i, result in enumerate(doc.get("checks") or []):
        by_name.setdefault(result["name"], []).append((i, result))
    out = []
    for name, results in by_name.items():
        if not results:
            continue
        worst_i, worst = min(
            results, key=lambda ir: (SEVERITY[ir[1]["status"]], -(ir[1]["figure"] or 0.0))
        )
        failing = []
        for _, r in results:
            names = [
                island_name(row["pair"] if row["pair"] is not None else row["island"],
                            row["mirrored"])
                for row in r["rows"]
                if row["status"] == FAIL
            ]  # fmt: skip
            if names:
                failing.append(island_group(r["part"], names))
        parts = []
        for i, r in results:
            ordered = sorted(
                enumerate(r["rows"]), key=lambda jr: (SEVERITY[jr[1]["status"]], jr[0])
            )
            rows = [
                {
                    "island": island_name(
                        row["pair"] if row["pair"] is not None else row["island"]
                    ),
                    "mirrored": row["mirrored"],
                    "status": row["status"],
                    "figure": figure(row["figure"], src, pointer("checks", i, "rows", j, "figure")),
                    "values": row_values(row["values"]),
                }
                for j, row in ordered[:MAX_ROWS]
            ]
            parts.append(
                {
                    "part": r["part"],
                    "status": r["status"],
                    "figure": figure(r["figure"], src, pointer("checks", i, "figure")),
                    "unit": r["unit"],
                    "tolerance": r["tolerance"],
                    "message": r["message"],
                    "fix": r["fix"],
                    "rows": rows,
                    "more_rows": max(0, len(r["rows"]) - MAX_ROWS),
                }
            )
        status = worst["status"]
        out.append(
            {
                "check": name,
                "id": f"check-{name}",
                "title": CHECK_TITLES.get(name, name),
                "status": status,
                "status_word": STATUS_WORDS[status],
                "figure": figure(worst["figure"], src, pointer("checks", worst_i, "figure")),
                "unit": worst["unit"],
                "figure_name": worst["figure_name"],
                "tolerance": worst["tolerance"],
                "message": worst["message"],
                "fix": worst["fix"] if status in (FAIL, INFO) else None,
                "part": worst["part"],
                "failing": failing,
                "failing_count": sum(g["count"] for g in failing),
                "parts": parts,
                "several_parts": len(parts) > 1,
            }
        )
    return out


def compat_table(doc: dict, row: dict, src: str) -> dict | None:
    """The renderer compatibility table: per renderer, the islands it would shade
    visibly off, the worst island, whether it counts toward the verdict, and the fix."""
    compat = doc.get("compatibility")
    if not compat:
        return None
    labels = doc.get("part_labels") or []

    def part_name(k):
        if len(labels) == 1 and k == 0:
            return ""  # one part: the island says where
        name = labels[k] if isinstance(k, int) and 0 <= k < len(labels) else f"part {k}"
        return name + ": "

    rows = []
    for name, r in compat["renderers"].items():
        summary = (row.get("renderers") or {}).get(name, {})
        worst = r.get("worst")
        islands = [
            {
                "where": f"{part_name(i['part'])}{island_name(i['island'], i['mirrored'])}",
                "p99": figure(
                    i["p99"], src, pointer("compatibility", "renderers", name, "islands", j, "p99")
                ),
                "off": bool(i["visibly_off"]),
            }
            for j, i in enumerate(r.get("islands") or [])
            if i["visibly_off"]
        ]
        rows.append(
            {
                "name": name,
                "description": r.get("description", ""),
                "source": r.get("source", ""),
                "off": int(r.get("islands_visibly_off", 0)),
                "islands": int(summary.get("islands", len(r.get("islands") or []))),
                "worst_p99": figure(
                    worst["p99"] if worst else None,
                    src,
                    pointer("compatibility", "renderers", name, "worst", "p99"),
                    text=f"{worst['p99']:.2f}°" if worst else "-",
                    unit="°",
                    step=0.01,
                ),
                "worst": f"{part_name(worst['part'])}"
                f"{island_name(worst['island'], worst['mirrored'])}"
                if worst
                else "-",
                "counts": bool(summary.get("counts")),
                "fix": r.get("fix", "") if r.get("islands_visibly_off") else "",
                "off_islands": islands[:MAX_ROWS],
            }
        )
    return {
        "threshold": compat["threshold_deg"],
        "reference": compat.get("reference", ""),
        "rows": rows,
    }


def map_sections(doc: dict) -> list[dict]:
    """Each UV picture with its layers (the first failing check's shown first), the
    normal map with the failing islands outlined, and the failing islands by name."""
    pictures = doc.get("pictures") or {}
    statuses = {}
    for r in doc.get("checks") or []:
        old = statuses.get(r["name"])
        if old is None or SEVERITY[r["status"]] < SEVERITY[old]:
            statuses[r["name"]] = r["status"]
    out = []
    for entry in pictures.get("maps") or []:
        layers = []
        for layer, info in (entry.get("layers") or {}).items():
            status = statuses.get(layer, worst_of(statuses.values()) if layer == OVERALL else "")
            layers.append(
                {
                    "name": layer,
                    "label": "all checks" if layer == OVERALL else layer,
                    "file": info["file"],
                    "status": status,
                    "unlabelled": int(info.get("unlabelled") or 0),
                }
            )
        shown = next((ly for ly in layers if ly["name"] != OVERALL and ly["status"] == FAIL),
                     layers[0] if layers else None)  # fmt: skip
        size = entry.get("map_size")
        scale = (
            f"box-filtered by {entry['factor']} x {entry['factor']}"
            if entry.get("factor", 1) > 1
            else (f"each texel drawn {entry['zoom']} x {entry['zoom']}"
                  if entry.get("zoom", 1) > 1 else "one picture texel per map texel")
        )  # fmt: skip
        out.append(
            {
                "id": f"uv-{entry['index']}",
                "title": entry.get("map") or "parts without a normal map (the unit UV square)",
                "parts": entry.get("parts") or [],
                "map_size": size,
                "size": entry.get("size"),
                "scale": scale,
                "layers": layers,
                "shown": shown,
                "normal": entry.get("normal"),
                "skipped": entry.get("skipped"),
                "failing": failing_by_checks(entry.get("failing") or []),
                "shared": len(entry.get("parts") or []) > 1,
            }
        )
    return out


def failing_by_checks(failing: list[dict]) -> list[dict]:
    """A UV picture's failing islands grouped by part and by the checks they fail."""
    groups: dict[tuple[str, tuple[str, ...]], list[str]] = {}
    for f in failing:
        key = (f["part"], tuple(f["checks"]))
        groups.setdefault(key, []).append(island_name(f["island"], f["mirrored"]))
    return [
        {**island_group(part, names), "checks": list(checks)}
        for (part, checks), names in groups.items()
    ]


def worst_of(statuses) -> str:
    statuses = list(statuses)
    return min(statuses, key=lambda s: SEVERITY[s]) if statuses else NOT_APPLICABLE


def legend() -> dict:
    """The colours of the UV pictures (the page's legend)."""
    return {
        "statuses": [
            {"status": s, "word": STATUS_WORDS[s], "colour": STATUS_COLOURS[s]}
            for s in reversed(STATUS_ORDER)
        ],
        "background": BACKGROUND,
        "outline": OUTLINE,
    }


def asset_report(doc: dict, file: str, name: str, viewers: list[dict]) -> dict:
    """The section of one asset from its `<name>.asset.json` (`doc`, read from `file`) and
    its views' A/B viewers (built by the page from the views' EXR)."""
    src = file
    row = doc  # the summary row's keys are the report's top level
    pictures = doc.get("pictures") or {}
    views = pictures.get("views") or {}
    slug_name = "".join(c if c.isalnum() or c in "_-" else "-" for c in name)
    return {
        "id": f"asset-{slug_name}",
        "name": name,
        "file": file,
        "asset": str(doc.get("asset", name)),
        "verdict": str(doc.get("verdict")),
        "summary": summary_line(row),
        "fixes": fix_lines(row),
        "coverage": figure(
            (doc.get("coverage") or {}).get("triangles_checked"),
            src,
            pointer("coverage", "triangles_checked"),
            text=percent((doc.get("coverage") or {}).get("triangles_checked")),
            unit="%",
            step=1,
        ),
        "cards": cards(doc, src),
        "one_part": len(doc.get("part_labels") or []) == 1,
        "compat": compat_table(doc, row, src),
        "maps": map_sections(doc),
        "maps_not_drawn": pictures.get("maps_not_drawn") or [],
        "legend": legend(),
        "views": viewers,
        "views_spp": views.get("spp"),
        "views_total": len((doc.get("views") or {}).get("views") or []),
        "heat_max": views.get("heat_max_deg"),
        "thumbnail": pictures.get("thumbnail"),
        "renderers_counted": list((doc.get("options") or {}).get("renderers") or []),
    }


# ---------------------------------------------------------------- a library
def verdict_line(row: dict) -> str:
    """A library row's short verdict: the failing checks (with their islands) and, with
    --renderer, the renderers that would shade it visibly off."""
    if row.get("verdict") == "error":
        return f"error: {row.get('error')}"
    failed: dict[str, int] = {}
    for f in row.get("failed") or []:
        failed[f["check"]] = failed.get(f["check"], 0) + len(f.get("islands") or [])
    parts = [
        f"{check} on {n} island{'s' * (n != 1)}" if n else check for check, n in failed.items()
    ]
    for name in row.get("renderers_off") or []:
        n = (row.get("renderers") or {}).get(name, {}).get("islands_visibly_off", 0)
        parts.append(f"{name}: {n} island{'s' * (n != 1)} visibly off")
    if not parts:
        counted = [k for k, r in (row.get("renderers") or {}).items() if r.get("counts")]
        shades = f"; {', '.join(counted)} shade{'s' * (len(counted) == 1)} it as intended"
        return "right: every check passes" + (shades if counted else "")
    return f"{row.get('verdict')}: " + "; ".join(parts)


def library_rows(rows: list[dict], src: str, folders: dict[str, dict]) -> dict:
    """The library table. `rows` are assets.jsonl's rows (read from `src`, a line each);
    `folders` maps an asset's id to what its folder holds: {"page": relative link or
    None, "thumbnail": relative path or None}."""
    out = []
    for n, row in enumerate(rows, 1):
        line = f"{src}#{n}"
        cov = row.get("coverage") or {}
        found = folders.get(row["id"], {})
        checks = sorted({f["check"] for f in row.get("failed") or []})
        modes = list(row.get("renderers_off") or [])
        out.append(
            {
                "asset": str(row["asset"]),
                "link": found.get("page"),
                "thumbnail": found.get("thumbnail"),
                "verdict": str(row["verdict"]),
                "verdict_key": VERDICT_ORDER.get(str(row["verdict"]), 3),
                "line": verdict_line(row),
                "checks": checks,
                "check_text": ", ".join(checks) or "-",
                "modes": modes,
                "mode_text": ", ".join(modes) or "-",
                "islands": figure(row.get("islands"), line, pointer("islands")),
                "coverage": figure(
                    cov.get("triangles_checked"),
                    line,
                    pointer("coverage", "triangles_checked"),
                    text=percent(cov.get("triangles_checked")),
                    unit="%",
                    step=1,
                ),
                "seconds": figure(
                    row.get("seconds"),
                    line,
                    pointer("seconds"),
                    text=seconds_text(row.get("seconds")),
                    step=0.1,
                ),
                "seconds_value": float(row.get("seconds") or 0.0),
                "error": row.get("error"),
            }
        )
    counts = {v: sum(r["verdict"] == v for r in out) for v in ("wrong", "error", "right")}
    return {
        "rows": out,
        "counts": counts,
        "all_checks": sorted({c for r in out for c in r["checks"]}),
        "all_modes": sorted({m for r in out for m in r["modes"]}),
    }
