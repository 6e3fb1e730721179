"""`nmcompare report DIR`: one HTML page built from whatever outputs a folder holds.

Kept apart from `report.py` (the terminal tables and heatmaps of `validate`): this module
only reads finished outputs, so it never imports Mitsuba. It collects each kind of output
it finds into plain dictionaries (the data model), renders them through the Jinja2
template `templates/index.html.j2` and writes `DIR/index.html` through an `OutputSet`.

Kinds read, each a section only when present (a missing kind is no section, a corrupt
one is one sentence as a `UserError`):

- `<name>.exr` of `render`: per mode linear radiance for the A/B view, header figures;
- `<name>.validate.exr` (+ `<name>.validate.<mode>.png`): the `--json` report in its header,
  the raster and path-traced normals, the heat maps;
- `bench.json` (+ `bench.png`), `stress.json` (+ `stress.png`), `furnace.json`
  (+ `furnace.png`), `assets.jsonl` (`validate` on a folder of assets).

Pixel data. Linear values are packed as little-endian half floats, interleaved RGB (or
XYZ for normals), zlib-compressed and base64-encoded inside the page, decoded in the
browser with `DecompressionStream`. Inlined rather than a side file: Chromium blocks
`fetch` of `file://` URLs, and one file is easier to pass on. Images larger than
`MAX_SIDE` are box-filtered by an integer factor first; the page states the factor.
Half floats hold 11 significant bits (relative error at most 2**-11) and clip at 65504.
PNGs the commands wrote (heat maps, plots, contact sheets) are linked by relative path in
`<img>` tags, which `file://` pages may load.
"""

from __future__ import annotations

import base64
import json
import math
import platform
import re
import zlib
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path

import numpy as np

from nmcompare import __version__
from nmcompare.assets.library import asset_id as library_id
from nmcompare.core import budget
from nmcompare.core.errors import UserError, cut
from nmcompare.io import exr, outputs
from nmcompare.io.exr import stack

PAGE_NAME = "index.html"
MAX_SIDE = 256
"""Longest side of the radiance and normal images inside the page, in pixels."""
PAGE_LIMIT_BYTES = 4 * 2**20
"""Stated bound on index.html for the default scene's outputs (`render`, `validate`,
`bench --quick`, `stress --quick` of scenes/cube.yaml at 512 x 512), tested with noise
that does not compress, which bounds any image of that size."""
HALF_MAX = 65504.0
SIG = 4  # significant digits of the figures in the tables


# ---------------------------------------------------------------- packing pixel data
def downsample_factor(height: int, width: int, max_side: int = MAX_SIDE) -> int:
    return max(1, math.ceil(max(height, width) / max_side))


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter (H, W, C) by `factor`; the last block row/column repeats the edge."""
    if factor == 1:
        return image.astype(np.float32, copy=False)
    h, w, c = image.shape
    hh, ww = math.ceil(h / factor), math.ceil(w / factor)
    padded = np.pad(image, ((0, hh * factor - h), (0, ww * factor - w), (0, 0)), mode="edge")
    blocks = padded.reshape(hh, factor, ww, factor, c).astype(np.float32)
    return blocks.mean(axis=(1, 3), dtype=np.float32)


def pack_half(image: np.ndarray) -> str:
    """(H, W, C) float -> base64 of zlib(little-endian float16, row-major, interleaved)."""
    clipped = np.clip(image, -HALF_MAX, HALF_MAX)  # NaN stays NaN; inf becomes 65504
    data = np.ascontiguousarray(clipped.astype("<f2")).tobytes()
    return base64.b64encode(zlib.compress(data, 6)).decode("ascii")


def unpack_half(text: str, shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of `pack_half` (tests read the page's data with it)."""
    raw = zlib.decompress(base64.b64decode(text))
    return np.frombuffer(raw, "<f2").reshape(shape).astype(np.float32)


def layer(key: str, label: str, kind: str, image: np.ndarray, factor: int) -> dict:
    small = downsample(image, factor)
    return {
        "key": key,
        "label": label,
        "kind": kind,  # "radiance": exposure + sRGB; "normal": n * 0.5 + 0.5
        "width": int(small.shape[1]),
        "height": int(small.shape[0]),
        "data": pack_half(small),
    }


# ---------------------------------------------------------------- table cells
def pointer(*parts) -> str:
    """RFC 6901 JSON pointer to a figure, so a test can find it in the JSON it came from."""
    return "".join("/" + str(p).replace("~", "~0").replace("/", "~1") for p in parts)


def fmt(value) -> str:
    if isinstance(value, bool) or value is None:
        return "-" if value is None else str(value)
    if isinstance(value, int):
        return str(value)
    if not math.isfinite(value):
        return str(value)
    return f"{value:.{SIG}g}"


def num(value, src: str, path: str, mark: str = "") -> dict:
    """A table cell that holds a figure: its text, and where it came from."""
    if value is None:
        return {"text": mark or "-"}
    shown = {"<=": "≤ "}.get(mark, mark)
    return {
        "text": shown + fmt(value),
        "value": repr(value),
        "src": src,
        "path": path,
        "mark": shown,
    }


def text(value) -> dict:
    return {"text": "" if value is None else str(value)}


# ---------------------------------------------------------------- reading outputs
def bad_file(path: Path, what: str) -> UserError:
    return UserError(
        f"{path} is not a readable nmcompare output ({cut(what, 120)}); run the command that "
        "wrote it again, or move it out of the folder."
    )


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise bad_file(path, str(err)) from None


def read_exr(path: Path):
    """Channels and nmcompare header of one EXR, after checking from its header alone
    that its pixels fit in memory (every channel is read, as float32 or uint32, and
    copied once: 8 bytes per channel and pixel). Files are read one at a time."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path), header_only=True) as file:
            header = file.header()  # a view that the file's closing empties: use it here
            (x0, y0), (x1, y1) = header["dataWindow"]
            pixels = (int(x1) - int(x0) + 1) * (int(y1) - int(y0) + 1)
            need = 8 * pixels * len(header["channels"])
    except Exception as err:  # OpenEXR raises bare Exceptions for truncated files
        raise bad_file(path, str(err) or type(err).__name__) from None
    available = budget.available_bytes()
    if available is not None and need > available:
        raise UserError(
            f"{path}: reading its layers needs about {need / 2**30:.1f} GiB of memory but only "
            f"{available / 2**30:.1f} GiB is available; free some memory or move the file out "
            "of the folder."
        )
    try:
        return exr.read_layers(path)
    except Exception as err:
        raise bad_file(path, str(err) or type(err).__name__) from None


def machine_of(meta: dict) -> dict | None:
    """The `machine` header (JSON) of a render or validate EXR; None where not recorded."""
    try:
        found = json.loads(str(meta["machine"]))
    except (KeyError, ValueError):
        return None
    return found if isinstance(found, dict) else None


def versions_of(meta: dict) -> dict[str, str]:
    return {k[len("version.") :]: str(v) for k, v in meta.items() if k.startswith("version.")}


def render_section(path: Path) -> dict | None:
    channels, meta = read_exr(path)
    if not meta:  # no nmcompare header: some other EXR (a texture, say), not an output
        return None
    modes = [m for m in str(meta.get("modes", "")).split(",") if m]
    if not modes or any(f"{m}.R" not in channels for m in modes):
        raise bad_file(path, "no radiance layers named in its nmcompare.modes header")
    h, w = channels[f"{modes[0]}.R"].shape
    factor = downsample_factor(h, w)
    layers = [layer(m, m, "radiance", stack(channels, m, "RGB"), factor) for m in modes]
    name = path.name[: -len(".exr")]
    seconds = {m: float(meta.get(f"seconds.{m}", "nan")) for m in modes}
    return {
        "id": "render-" + slug(name),
        "name": name,
        "file": path.name,
        "png": f"{name}.png" if (path.parent / f"{name}.png").is_file() else None,
        "config_path": str(meta.get("config_path", "")),
        "settings": {k: str(meta.get(k, "")) for k in ("spp", "seed", "max_depth", "variant")},
        "plan": str(meta.get("plan", "")),
        "size": [int(w), int(h)],
        "factor": factor,
        "seconds": [
            {"mode": m, "cell": num(s, f"{path.name}#header", pointer(f"seconds.{m}"))}
            for m, s in seconds.items()
        ],
        "versions": versions_of(meta),
        "machine": machine_of(meta),
        "viewer": {"id": "ab-" + slug(name), "layers": layers, "a": modes[0], "b": modes[-1]},
    }


STAT_KEYS = ("pixels", "mean", "p95", "p99", "max", "over")


def validate_section(path: Path) -> dict | None:
    channels, meta = read_exr(path)
    if not meta:
        return None
    name = path.name[: -len(".validate.exr")]
    src = f"{path.name}#report"
    try:
        report = json.loads(meta["report"])
        tolerance = float(report["tolerance_deg"])
        modes = []
        for mode, r in report["modes"].items():
            base = ("modes", mode)
            overall = [num(r["overall"][k], src, pointer(*base, "overall", k)) for k in STAT_KEYS]
            groups: dict[str, list] = {}
            for island, s in r["per_island"].items():
                cause = r["diagnosis"].get(island)
                if cause is None:
                    cause = "agrees" if s["pixels"] else "not seen (no pixel compared)"
                cells = [num(s[k], src, pointer(*base, "per_island", island, k)) for k in STAT_KEYS]
                groups.setdefault(cause, []).append({"island": island, "cells": cells})
            ordered = sorted(groups.items(), key=lambda g: (g[0] == "agrees", -len(g[1])))
            heat = f"{name}.validate.{mode}.png"
            modes.append(
                {
                    "mode": mode,
                    "agrees": bool(r["agrees"]),
                    "overall": overall,
                    "policy": num(r["policy_share"], src, pointer(*base, "policy_share")),
                    "undefined": int(r["undefined_normals"]),
                    "groups": [{"cause": c, "islands": i} for c, i in ordered],
                    "heatmap": heat if (path.parent / heat).is_file() else None,
                }
            )
        shading = report.get("shading_check")
        if shading:
            shading = {
                "lights": shading["lights"],
                "agrees": shading["agrees"],
                "cells": [
                    num(shading[k], src, pointer("shading_check", k))
                    for k in ("pixels", "max_relative", "p99_relative")
                ],
            }
        names = ["raster", *(m["mode"] for m in modes)]
        h, w = channels["raster.normal.X"].shape
        factor = downsample_factor(h, w)
        layers = [
            layer(n, f"{n} normal", "normal", stack(channels, f"{n}.normal", "XYZ"), factor)
            for n in names
            if f"{n}.normal.X" in channels
        ]
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise bad_file(path, f"its validation report lacks {err}") from None
    return {
        "id": "validate-" + slug(name),
        "name": name,
        "file": path.name,
        "tolerance": tolerance,
        "disagreeing": list(report.get("disagreeing", [])),
        "modes": modes,
        "shading": shading,
        "size": [int(w), int(h)],
        "factor": factor,
        "config_path": str(meta.get("config_path", "")),
        "versions": versions_of(meta),
        "machine": machine_of(meta),
        "viewer": {"id": "abn-" + slug(name), "layers": layers, "a": "raster", "b": names[-1]},
    }


def bench_section(path: Path) -> dict:
    data = read_json(path)
    src = path.name
    try:
        header, tabs = data["header"], data["tables"]
        tables = []
        for key, what in (("", "against its own reference"), ("_truth", "against the truth")):
            et, ee = tabs.get(f"equal_time{key}"), tabs.get(f"equal_error{key}")
            if et:
                tables.append(
                    curve_table(
                        f"Equal time: RMSE {what}",
                        "seconds",
                        et["seconds"],
                        et["errors"],
                        src,
                        f"equal_time{key}",
                        "errors",
                    )
                )
            if ee:
                tables.append(
                    curve_table(
                        f"Equal error: seconds to reach RMSE {what}",
                        "RMSE",
                        ee["targets"],
                        ee["seconds"],
                        src,
                        f"equal_error{key}",
                        "seconds",
                    )
                )
        refs = [
            {
                "name": f"{r['mode']}/{r['plan']}",
                "cells": [
                    num(r[k], src, pointer("references", i, k))
                    for k in ("spp", "rmse", "predicted_rmse", "smallest_error", "ratio")
                ],
            }
            for i, r in enumerate(data.get("references", []))
        ]
        scene = str(header["scene"])
        size = "x".join(str(s) for s in header["size"])
        spps = ", ".join(str(s) for s in header["spps"])
        machine = dict(header.get("machine", {}))
        versions = dict(header.get("versions", {}))
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise bad_file(path, f"lacks {err}") from None
    return {
        "id": "bench",
        "file": src,
        "png": "bench.png" if (path.parent / "bench.png").is_file() else None,
        "scene": scene,
        "size": size,
        "spps": spps,
        "seeds": header.get("seeds"),
        "quick": bool(header.get("quick")),
        "tables": tables,
        "references": refs,
        "machine": machine,
        "versions": versions,
    }


def curve_table(title, head, columns, rows, src, key, field) -> dict:
    """One equal-time or equal-error table: a row per mode/plan, cells [value, mark]."""
    return {
        "title": title,
        "head": [
            num(c, src, pointer("tables", key, head_key(key), i)) for i, c in enumerate(columns)
        ],
        "head_unit": "s" if head == "seconds" else "RMSE",
        "rows": [
            {
                "name": name,
                "cells": [
                    num(value, src, pointer("tables", key, field, name, i, 0), mark)
                    if value is not None
                    else text(mark or "-")
                    for i, (value, mark) in enumerate(cells)
                ],
            }
            for name, cells in rows.items()
        ],
    }


def head_key(key: str) -> str:
    return "seconds" if key.startswith("equal_time") else "targets"


STRESS_KEYS = ("nan", "inf", "negative", "fringe", "max", "max_over_bound", "seconds")


def stress_section(path: Path) -> dict:
    data = read_json(path)
    src = path.name
    try:
        cases = []
        for i, case in enumerate(data["cases"]):
            rows = [
                {
                    "mode": f["mode"] + (f" (= {f['same_as']})" if f.get("same_as") else ""),
                    "cells": [
                        num(f[k], src, pointer("cases", i, "results", j, k)) for k in STRESS_KEYS
                    ],
                }
                for j, f in enumerate(case["results"])
            ]
            cases.append(
                {
                    "name": case["name"],
                    "description": case["description"],
                    "refused": case["refused"],
                    "rows": rows,
                }
            )
        section = {
            "id": "stress",
            "file": src,
            "png": "stress.png" if (path.parent / "stress.png").is_file() else None,
            "quick": bool(data["quick"]),
            "ok": bool(data["ok"]),
            "problems": list(data["problems"]),
            "modes": list(data["modes"]),
            "seconds": fmt(float(data["seconds"])),
            "cases": cases,
        }
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise bad_file(path, f"lacks {err}") from None
    return section


FURNACE_KEYS = ("mean", "se", "expected", "min", "max")


def furnace_section(path: Path) -> dict:
    data = read_json(path)
    src = path.name
    try:
        rows = [
            {
                "case": r["case"],
                "label": r["label"],
                "checked": bool(r["checked"]),
                "cells": [
                    num(r[k], src, pointer("rows", i, k))
                    if k != "expected" or r["integrator"] == "furnace"
                    else {"text": "(1)"}
                    for k in FURNACE_KEYS
                ],
            }
            for i, r in enumerate(data["rows"])
        ]
        section = {
            "id": "furnace",
            "file": src,
            "png": "furnace.png" if (path.parent / "furnace.png").is_file() else None,
            "quick": bool(data["quick"]),
            "ok": bool(data["ok"]),
            "problems": list(data["problems"]),
            "settings": dict(data["settings"]),
            "t": fmt(float(data["t"])),
            "seconds": fmt(float(data["seconds"])),
            "rows": rows,
        }
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise bad_file(path, f"lacks {err}") from None
    return section


def assets_section(path: Path) -> dict:
    rows = []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise bad_file(path, str(err)) from None
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        src = f"{path.name}#{n}"
        try:
            row = json.loads(line)
            worst = row.get("worst") or {}
            coverage = row.get("coverage") or {}
            folder = path.parent / asset_id(str(row["asset"]))
            link = None
            if folder.is_dir():
                link = folder.name + ("/index.html" if (folder / PAGE_NAME).is_file() else "/")
            rows.append(
                {
                    "asset": str(row["asset"]),
                    "link": link,
                    "verdict": str(row["verdict"]),
                    "primitives": num(row.get("primitives"), src, pointer("primitives")),
                    "islands": num(row.get("islands"), src, pointer("islands")),
                    "worst": (
                        f"primitive {worst.get('primitive')} ({worst.get('material')}), "
                        f"island {worst.get('island')}: {worst.get('cause')}"
                        if worst
                        else ""
                    ),
                    "worst_p99": num(worst.get("p99_deg"), src, pointer("worst", "p99_deg")),
                    "coverage": num(
                        coverage.get("triangles"), src, pointer("coverage", "triangles")
                    ),
                    "unchecked": num(
                        coverage.get("islands_unchecked"),
                        src,
                        pointer("coverage", "islands_unchecked"),
                    ),
                    "not_checked": ", ".join(map(str, row.get("not_checked") or [])),
                    "seconds": num(row.get("seconds"), src, pointer("seconds")),
                    "error": row.get("error"),
                }
            )
        except (ValueError, KeyError, TypeError, AttributeError) as err:
            raise UserError(
                f"{path} line {n} is not an asset row ({cut(err, 80)}); run nmcompare validate "
                "on the folder again, or move the file away."
            ) from None
    return {"id": "assets", "file": path.name, "rows": rows}


def asset_id(asset: str) -> str:
    """The folder of an asset's outputs, named as `nmcompare.assets.library` names it."""

    return library_id(asset)


def slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", name)


def collect(folder: Path) -> dict:
    """Everything the page shows, as plain data (the template's only input)."""
    renders, validates = [], []
    for path in sorted(folder.glob("*.exr")):
        if path.name.endswith(".validate.exr"):
            validates.append(validate_section(path))
        else:
            renders.append(render_section(path))
    renders, validates = [r for r in renders if r], [v for v in validates if v]
    bench = bench_section(folder / "bench.json") if (folder / "bench.json").is_file() else None
    stress = stress_section(folder / "stress.json") if (folder / "stress.json").is_file() else None
    furnace = (
        furnace_section(folder / "furnace.json") if (folder / "furnace.json").is_file() else None
    )
    assets = (
        assets_section(folder / "assets.jsonl") if (folder / "assets.jsonl").is_file() else None
    )
    if not (renders or validates or bench or stress or furnace or assets):
        raise UserError(
            f"'{folder}' holds no nmcompare outputs (<scene>.exr, <scene>.validate.exr, "
            "bench.json, stress.json, furnace.json, assets.jsonl); run render, validate, bench, "
            "stress or furnace "
            "with --out pointing there first."
        )
    results = [
        *(
            {
                "kind": "render",
                "file": r["file"],
                "scene": r["config_path"],
                "versions": r["versions"],
            }
            for r in renders
        ),
        *(
            {
                "kind": "validate",
                "file": v["file"],
                "scene": v["config_path"] or f"scene '{v['name']}'",
                "versions": v["versions"],
            }
            for v in validates
        ),
    ]
    if bench:
        results.append(
            {
                "kind": "bench",
                "file": bench["file"],
                "scene": bench["scene"],
                "versions": bench["versions"],
            }
        )
    if stress:
        results.append(
            {
                "kind": "stress",
                "file": stress["file"],
                "scene": "built-in hard cases",
                "versions": {},
            }
        )
    if furnace:
        results.append(
            {
                "kind": "furnace",
                "file": furnace["file"],
                "scene": "built-in white furnace",
                "versions": {},
            }
        )
    if assets:
        results.append(
            {
                "kind": "assets",
                "file": assets["file"],
                "scene": f"{len(assets['rows'])} assets",
                "versions": {},
            }
        )
    viewers = [s["viewer"] for s in (*renders, *validates)]
    return {
        "title": f"nmcompare report: {folder.resolve().name}",
        "built": {
            "when": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "nmcompare": __version__,
            "host": f"{platform.system()} {platform.machine()}, Python {platform.python_version()}",
        },
        "machine": bench["machine"] if bench else first_machine(renders, validates),
        "results": results,
        "renders": renders,
        "validates": validates,
        "bench": bench,
        "stress": stress,
        "furnace": furnace,
        "assets": assets,
        "viewers": viewers,
        "max_side": MAX_SIDE,
    }


def first_machine(*sections) -> dict | None:
    for group in sections:
        for section in group:
            if section.get("machine"):
                return section["machine"]
    return None


# ---------------------------------------------------------------- writing the page
def page_asset(name: str) -> str:
    return (
        resources.files("nmcompare.present").joinpath("templates", name).read_text(encoding="utf-8")
    )


def render_html(data: dict) -> str:
    import jinja2

    env = jinja2.Environment(
        autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True
    )
    template = env.from_string(page_asset("index.html.j2"))
    viewers = json.dumps(data["viewers"], separators=(",", ":")).replace("</", "<\\/")
    return template.render(
        **data, viewers_json=viewers, css=page_asset("page.css"), js=page_asset("page.js")
    )


def build(folder: str | Path) -> Path:
    """Write FOLDER/index.html from the outputs in FOLDER; returns its path."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(
            f"'{folder}' is not a folder; name the output folder of render, validate, bench "
            "or stress (their --out)."
        )
    outputs.ensure_output_dir(folder)  # writable, or one sentence
    with outputs.output_lock(folder), outputs.OutputSet(folder) as outs:
        html = render_html(collect(folder))
        outs.stage(PAGE_NAME, lambda temp: Path(temp).write_text(html, encoding="utf-8"))
        (path,) = outs.commit()
    return path
