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
from nmcompare.assets.library import JSONL_NAME
from nmcompare.assets.library import asset_id as library_id
from nmcompare.core import budget
from nmcompare.core.errors import UserError, cut
from nmcompare.core.signals import import_held
from nmcompare.io import exr, inputs, outputs
from nmcompare.io.exr import stack
from nmcompare.present import asset_page, headers
from nmcompare.present.headers import Notes

PAGE_NAME = "index.html"
MAX_SIDE = 256
"""Longest side of the radiance and normal images inside the page, in pixels."""
PAGE_LIMIT_BYTES = 4 * 2**20
"""Stated bound on index.html for the default scene's outputs (`render`, `validate`,
`bench --quick`, `stress --quick` of scenes/cube.yaml at 512 x 512), tested with noise
that does not compress, which bounds any image of that size."""
HALF_MAX = 65504.0
SIG = 4  # significant digits of the figures in the tables
MAX_JSON_BYTES = 256 * 2**20
"""Largest bench.json, stress.json, furnace.json or assets.jsonl read (a full bench's JSON
is well under 1 MiB)."""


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
    """A table cell that holds a figure: its text, and where it came from; TypeError for a
    value that is not a number (the caller names the file)."""
    if value is None:
        return {"text": mark or "-"}
    if not isinstance(value, int | float):
        raise TypeError(f"{path} = {cut(repr(value), 30)}, not a number")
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


def read_text(path: Path) -> str:
    """A JSON output's text: a regular file (never a FIFO's wait), at most MAX_JSON_BYTES."""
    try:
        return inputs.read_regular(path, limit=MAX_JSON_BYTES).decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise bad_file(path, str(err)) from None


def read_json(path: Path):
    try:
        return json.loads(read_text(path))
    except (ValueError, RecursionError) as err:
        raise bad_file(path, str(err) or type(err).__name__) from None


def read_exr(path: Path):
    """Channels and nmcompare header of one EXR, after checking from its header alone
    that its pixels fit in memory (every channel is read, as float32 or uint32, and
    copied once: 8 bytes per channel and pixel). Files are read one at a time."""
    import OpenEXR

    try:
        inputs.check_regular(path)  # OpenEXR opens by name: a FIFO there would block it
    except OSError as err:
        raise bad_file(path, str(err)) from None
    try:
        with inputs.quiet(), OpenEXR.File(str(path), header_only=True) as file:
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
        with inputs.quiet() as printed:  # OpenEXR's C library prints its own complaints
            return exr.read_layers(path)
    except Exception as err:
        what = printed.first_line or str(err) or type(err).__name__
        raise bad_file(path, what) from None


def image_of(channels: dict, prefix: str, names: str, file: str, notes: Notes):
    """(H, W, len(names)) float32 of the channels `prefix.<c>`, or None (and a note) when
    one is missing or they differ in size (an EXR may subsample a channel)."""
    found = [channels.get(f"{prefix}.{c}") for c in names]
    if all(a is None for a in found):
        return None
    shapes = {getattr(a, "shape", None) for a in found}
    if None in shapes or len(shapes) != 1 or len(next(iter(shapes))) != 2:
        why = f"lacks one of its channels {', '.join(names)} or they differ in size"
        notes.skip(file, f"layer {prefix}", why, "the layer", header=False)
        return None
    return stack(channels, prefix, names).astype(np.float32)


def machine_of(meta: dict, file: str, notes: Notes) -> dict | None:
    """The `machine` header (JSON) of a render or validate EXR, its fields' types checked;
    None where not recorded or malformed (with a note)."""
    found = headers.json_value(meta, "machine", file, notes)
    return headers.machine(found, file, "machine", notes)


def render_section(path: Path, notes: Notes) -> dict | None:
    channels, meta = read_exr(path)
    if not meta:  # no nmcompare header: some other EXR (a texture, say), not an output
        return None
    file = path.name
    modes = headers.mode_names(headers.text(meta, "modes", file, notes), file, "modes", notes)
    images = {m: image_of(channels, m, "RGB", file, notes) for m in modes}
    images = {m: im for m, im in images.items() if im is not None}
    if not images:
        raise bad_file(path, "no radiance layers named in its nmcompare.modes header")
    modes = list(images)
    h, w = images[modes[0]].shape[:2]
    factor = downsample_factor(h, w)
    layers = [layer(m, m, "radiance", images[m], factor) for m in modes]
    name = path.name[: -len(".exr")]
    seconds = {m: headers.number(meta, f"seconds.{m}", file, notes) for m in modes}
    return {
        "id": "render-" + slug(name),
        "name": name,
        "file": path.name,
        "png": f"{name}.png" if (path.parent / f"{name}.png").is_file() else None,
        "config_path": headers.text(meta, "config_path", file, notes),
        "settings": {
            k: headers.text(meta, k, file, notes) for k in ("spp", "seed", "max_depth", "variant")
        },
        "plan": headers.text(meta, "plan", file, notes),
        "size": [int(w), int(h)],
        "factor": factor,
        "seconds": [
            {"mode": m, "cell": num(s, f"{path.name}#header", pointer(f"seconds.{m}"))}
            for m, s in seconds.items()
        ],
        "versions": headers.versions(meta, file, notes),
        "machine": machine_of(meta, file, notes),
        "viewer": {"id": "ab-" + slug(name), "layers": layers, "a": modes[0], "b": modes[-1]},
    }


STAT_KEYS = ("pixels", "mean", "p95", "p99", "max", "over")


def validate_section(path: Path, notes: Notes) -> dict | None:
    channels, meta = read_exr(path)
    if not meta:
        return None
    name = path.name[: -len(".validate.exr")]
    src = f"{path.name}#report"
    section = "the file's section"
    if "report" not in meta:
        notes.skip(path.name, "report", "is missing", section)
        return None
    report = headers.json_value(meta, "report", path.name, notes, section)
    if report is None:
        return None
    try:
        tolerance = report["tolerance_deg"]
        if isinstance(tolerance, bool) or not isinstance(tolerance, int | float):
            raise TypeError(f"tolerance_deg = {cut(repr(tolerance), 30)}, not a number")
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
        normals = {n: image_of(channels, f"{n}.normal", "XYZ", path.name, notes) for n in names}
        if normals["raster"] is None:
            raise KeyError("raster.normal")
        h, w = normals["raster"].shape[:2]
        factor = downsample_factor(h, w)
        layers = [
            layer(n, f"{n} normal", "normal", normals[n], factor)
            for n in names
            if normals[n] is not None and normals[n].shape[:2] == (h, w)
        ]
        disagreeing = [str(m) for m in report.get("disagreeing", [])]
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        what = f"lacks {err}" if isinstance(err, KeyError) else f"is malformed ({cut(err, 80)})"
        notes.skip(path.name, "report", what, section)
        return None
    return {
        "id": "validate-" + slug(name),
        "name": name,
        "file": path.name,
        "tolerance": tolerance,
        "disagreeing": disagreeing,
        "modes": modes,
        "shading": shading,
        "size": [int(w), int(h)],
        "factor": factor,
        "config_path": headers.text(meta, "config_path", path.name, notes),
        "versions": headers.versions(meta, path.name, notes),
        "machine": machine_of(meta, path.name, notes),
        "viewer": {"id": "abn-" + slug(name), "layers": layers, "a": "raster", "b": names[-1]},
    }


def bench_section(path: Path, notes: Notes) -> dict:
    data = read_json(path)
    src = path.name
    try:
        header, tabs = data["header"], data["tables"]
        tables = []
        for key, what in (
            ("", "against the mode's full reference"),
            ("_truth", "against the truth"),
        ):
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
                        f"Equal error: seconds to reach full's own RMSE at N spp (the columns) "
                        f"{what}",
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
        machine = headers.machine(header.get("machine"), src, "header.machine", notes)
        versions = headers.versions(dict(header.get("versions", {})), src, notes, prefix="")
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
            "settings": {k: str(data["settings"][k]) for k in ("width", "spp", "seeds")},
            "t": fmt(float(data["t"])),
            "seconds": fmt(float(data["seconds"])),
            "rows": rows,
        }
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise bad_file(path, f"lacks {err}") from None
    return section


def asset_id(asset: str) -> str:
    """The folder of an asset's outputs, named as `nmcompare.assets.library` names it."""

    return library_id(asset)


def slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", name)


KNOWN_FILES = ("bench.json", "stress.json", "furnace.json", "assets.jsonl")


def readable(path: Path) -> bool:
    """Whether an output file is there to read: False when missing; a folder, FIFO,
    device or link loop in its place is one sentence (checked by `stat`, never opened)."""
    what = inputs.describe_path(path)
    if what == "missing":
        return False
    if what is not None:
        raise UserError(f"{path} is {what}, not an nmcompare output; move it out of the folder.")
    return True


def collect(folder: Path) -> dict:
    """Everything the page shows, as plain data (the template's only input)."""
    notes = Notes()
    renders, validates = [], []
    for path in sorted(folder.glob("*.exr")):
        if not readable(path):
            continue  # a link that went away since the listing
        if path.name.endswith(VIEWS_SUFFIX):  # an asset's views: its section reads them
            continue
        if path.name.endswith(".validate.exr"):
            validates.append(validate_section(path, notes))
        else:
            renders.append(render_section(path, notes))
    renders, validates = [r for r in renders if r], [v for v in validates if v]
    found = {name: readable(folder / name) for name in KNOWN_FILES}
    bench = bench_section(folder / "bench.json", notes) if found["bench.json"] else None
    stress = stress_section(folder / "stress.json") if found["stress.json"] else None
    furnace = furnace_section(folder / "furnace.json") if found["furnace.json"] else None
    assets = library_section(folder / "assets.jsonl") if found["assets.jsonl"] else None
    asset_reports = asset_sections(folder, notes)
    if not (renders or validates or bench or stress or furnace or assets or asset_reports):
        if notes:
            raise UserError(f"'{folder}' holds no readable nmcompare output: {notes[0]}")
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
    viewers += [v for a in asset_reports for v in a["views"]]
    results[:0] = [
        {"kind": "asset", "file": a["file"], "scene": a["asset"], "versions": a["versions"]}
        for a in asset_reports
    ]
    return {
        "title": f"nmcompare report: {folder.resolve().name}",
        "built": {
            "when": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "nmcompare": __version__,
            "host": f"{platform.system()} {platform.machine()}, Python {platform.python_version()}",
        },
        "machine": bench["machine"] if bench else first_machine(renders, validates, asset_reports),
        "results": results,
        "renders": renders,
        "validates": validates,
        "bench": bench,
        "stress": stress,
        "furnace": furnace,
        "assets": assets,
        "asset_reports": asset_reports,
        "viewers": viewers,
        "max_side": MAX_SIDE,
        "notes": list(notes),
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


def script_json(value) -> str:
    """JSON that is safe inside a <script> element: `<`, `>` and `&` as \\u escapes (the
    standard rule), so no value can close the element or open a comment (`<!--`)."""
    text = json.dumps(value, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def render_html(data: dict) -> str:
    jinja2 = import_held("jinja2")  # held: see `import_held`

    env = jinja2.Environment(
        autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True
    )
    template = env.from_string(page_asset("index.html.j2"))
    viewers = script_json(data["viewers"])
    return template.render(
        **data, viewers_json=viewers, css=page_asset("page.css"), js=page_asset("page.js")
    )


def build(folder: str | Path, holder=None) -> Path:
    """Write FOLDER/index.html from the outputs in FOLDER; returns its path. `holder.outputs`
    is set to the OutputSet (the CLI tells from it whether a signal came after the commit)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(
            f"'{folder}' is not a folder; name the output folder of render, validate, bench "
            "or stress (their --out)."
        )
    outputs.ensure_output_dir(folder)  # writable, or one sentence
    with outputs.output_lock(folder), outputs.OutputSet(folder) as outs:
        if holder is not None:
            holder.outputs = outs
        html = render_html(collect(folder))
        outs.stage(PAGE_NAME, lambda temp: Path(temp).write_text(html, encoding="utf-8"))
        stage_asset_pages(folder, outs)
        path = outs.commit()[0]
    return path


# ---------------------------------------------------------------- assets and libraries
ASSET_SUFFIX = ".asset.json"
VIEWS_SUFFIX = ".views.exr"


def asset_sections(folder: Path, notes: Notes) -> list[dict]:
    """A section per `<name>.asset.json` in `folder` (`validate model.glb --out folder`),
    with its views' A/B viewers from `<name>.views.exr`."""
    out = []
    for path in sorted(folder.glob("*" + ASSET_SUFFIX)):
        if not readable(path):
            continue  # a link that went away since the listing
        doc = read_json(path)
        name = path.name[: -len(ASSET_SUFFIX)]
        try:
            if not isinstance(doc, dict):
                raise TypeError("not a JSON object")
            viewers, meta = asset_viewers(folder, doc, name)
            section = asset_page.asset_report(doc, path.name, name, viewers)
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
            raise bad_file(path, f"is not an asset report ({cut(err, 80)})") from None
        named = [layer["file"] for m in section["maps"] for layer in m["layers"]]
        named += [m["normal"] for m in section["maps"] if m["normal"]]
        for file in named:  # the page would show a broken image: one sentence instead
            if Path(file).name != file or not readable(folder / file):
                raise bad_file(path, f"names the picture {cut(file, 60)}, which is not there")
        source = str(doc["pictures"]["views"]["file"]) if viewers else path.name
        section["versions"] = headers.versions(meta, source, notes)
        section["machine"] = machine_of(meta, source, notes)
        section["library"] = "../" + PAGE_NAME if (folder.parent / JSONL_NAME).is_file() else None
        out.append(section)
    return out


def asset_viewers(folder: Path, doc: dict, name: str) -> tuple[list[dict], dict]:
    """One A/B viewer per picture view of an asset: each mode's radiance and angle heat
    map (`nmcompare.assets.pictures`), and the EXR's header."""
    views = (doc.get("pictures") or {}).get("views")
    if not views:
        return [], {}
    path = folder / str(views["file"])
    if Path(views["file"]).name != views["file"] or not readable(path):
        raise bad_file(folder / f"{name}{ASSET_SUFFIX}", f"names a missing {views['file']}")
    channels, meta = read_exr(path)
    modes = [str(m) for m in views["modes"]]
    heat_max = float(views["heat_max_deg"])
    out = []
    for k, view in enumerate(views["views"]):
        try:
            radiance = {m: stack(channels, f"view{k}.{m}", "RGB") for m in modes}
            compared = stack(channels, f"view{k}.compared", "Y") > 0
            angle = {  # NaN in the page: the viewer paints it as "not compared"
                m: np.where(compared, stack(channels, f"view{k}.{m}.angle", "Y"), np.nan)
                for m in modes
            }
        except KeyError as err:
            raise bad_file(path, f"lacks the channel {err}") from None
        h, w = radiance[modes[0]].shape[:2]
        factor = downsample_factor(h, w)
        layers = [layer(m, f"{m} radiance", "radiance", radiance[m], factor) for m in modes]
        for m in modes:
            heat = layer(f"{m}.angle", f"{m} angle", "angle", angle[m], factor)
            heat.update(max=heat_max, lut="magma")
            layers.append(heat)
        out.append(
            {
                "id": f"view-{slug(name)}-{k}",
                "layers": layers,
                "a": modes[0],
                "b": modes[-1],
                "luts": {"magma": magma_lut()},
                "view": [float(c) for c in view["view"]],
                "size": [int(w), int(h)],
                "factor": factor,
            }
        )
    return out, meta


def magma_lut() -> list[int]:
    """The angle colour scale: matplotlib's magma as 256 8-bit sRGB triples (flat)."""
    colormaps = import_held("matplotlib").colormaps  # held: see `import_held`
    colours = colormaps["magma"](np.linspace(0.0, 1.0, 256))[:, :3]
    return [int(v) for v in np.round(colours * 255).astype(int).ravel()]


def library_section(path: Path) -> dict:
    """The library table of `assets.jsonl` (`validate DIR --out OUT`): a row per asset
    with its thumbnail and a link to its own page (OUT/<asset-id>/index.html)."""
    rows = []
    lines = read_text(path).splitlines()
    folders = {}
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            row["id"] = asset_id(str(row["asset"]))
            rows.append(row)
            folders[row["id"]] = asset_folder(path.parent / row["id"])
        except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as err:
            raise UserError(
                f"{path} line {n} is not an asset row ({cut(err, 80)}); run nmcompare validate "
                "on the folder again, or move the file away."
            ) from None
    try:
        table = asset_page.library_rows(rows, path.name, folders)
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise UserError(
            f"{path} holds a row that is not an asset row ({cut(err, 80)}); run nmcompare "
            "validate on the folder again, or move the file away."
        ) from None
    return {"id": "assets", "file": path.name, **table}


def asset_folder(folder: Path) -> dict:
    """What a library asset's folder offers the table: its page (built when it holds an
    asset report) and its thumbnail, as paths relative to the library's folder."""
    here = folder.is_dir() and not folder.is_symlink()
    reports = [p for p in sorted(folder.glob("*" + ASSET_SUFFIX)) if readable(p)] if here else []
    if not reports:
        return {"page": None, "thumbnail": None}
    thumbnail = None
    doc = read_json(reports[0])
    found = (doc.get("pictures") or {}).get("thumbnail") if isinstance(doc, dict) else None
    if isinstance(found, str) and Path(found).name == found and readable(folder / found):
        thumbnail = f"{folder.name}/{found}"
    return {"page": f"{folder.name}/{PAGE_NAME}", "thumbnail": thumbnail}


def stage_asset_pages(folder: Path, outs) -> None:
    """A library's assets each get their own page, OUT/<asset-id>/index.html, staged in the
    same output set as the library's page (all of them replaced, or none)."""
    jsonl = folder / JSONL_NAME
    if not jsonl.is_file():
        return
    for row in library_section(jsonl)["rows"]:
        if row["link"] is None:
            continue
        sub = folder / Path(row["link"]).parent
        html = render_html(collect(sub))
        outs.stage(row["link"], lambda temp, html=html: Path(temp).write_text(html, "utf-8"))
