"""A glTF's JSON from a stranger: parsed with its nesting bounded, then read through typed
accessors that name the JSON path of whatever is wrong (`nodes[2].matrix`,
`accessors[3].componentType`), so every refusal is a phrase a user can act on.

Nesting. Python's `json` decoder recurses once per nested array or object and stops with
`RecursionError` near the interpreter's recursion limit (an `extras` nested 100,000 deep
does that), and any later recursive walk of the parsed tree would too. glTF's own schema
nests about eight levels (root, meshes, a mesh, primitives, a primitive, targets, ...), so
`nesting_depth` counts the depth of the raw bytes first and a document deeper than
`MAX_DEPTH` is refused before it is parsed.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np

from nmcompare.core.errors import quote
from nmcompare.io.parsed import BadFile, Unsupported

MAX_DEPTH = 128
"""Arrays and objects within each other: 16 times what glTF's schema needs, well below the
depth at which Python's recursion limit stops `json`."""

_ESCAPE = re.compile(rb"\\.", re.DOTALL)  # a JSON escape pair: its second byte is not syntax
_NOT_SYNTAX = bytes(sorted(set(range(256)) - set(b'"[]{}')))
_CHUNK = 1 << 22


def nesting_depth(raw: bytes, stop_above: int = MAX_DEPTH) -> int:
    """The deepest nesting of arrays and objects in JSON text (brackets inside strings do
    not count); the scan stops early once it passes `stop_above`. Linear in the size, in
    chunks of a few MiB: only quotes and brackets are kept (after dropping escape pairs,
    so an escaped quote does not end a string), then depth is a cumulative sum."""
    kept = np.frombuffer(_ESCAPE.sub(b"", raw).translate(None, _NOT_SYNTAX), np.uint8)
    depth = parity = deepest = 0
    for start in range(0, len(kept), _CHUNK):
        part = kept[start : start + _CHUNK]
        inside = (np.cumsum(part == ord('"'), dtype=np.int64) + parity) & 1
        outside = inside == 0
        opens = outside & ((part == ord("[")) | (part == ord("{")))
        closes = outside & ((part == ord("]")) | (part == ord("}")))
        level = np.cumsum(opens.astype(np.int64) - closes, dtype=np.int64) + depth
        deepest = max(deepest, int(level.max()))
        depth, parity = int(level[-1]), int(inside[-1])
        if deepest > stop_above:
            break
    return deepest


def load_json(raw: bytes) -> dict:
    """The document of a .gltf file or a GLB JSON chunk (a UTF-8 byte-order mark and the
    NUL or space padding some writers leave are ignored)."""
    raw = raw.removeprefix(b"\xef\xbb\xbf").rstrip(b"\0 ")
    depth = nesting_depth(raw)
    if depth > MAX_DEPTH:
        raise Unsupported(
            f"nests its JSON arrays and objects more than {MAX_DEPTH} levels deep, the most "
            "nmcompare reads (glTF's own structure needs about 8)",
            "remove or flatten the deeply nested `extras` or `extensions` data",
        )
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadFile(f"bad JSON: {exc}") from None
    except RecursionError:  # not reached below MAX_DEPTH; kept as the last guard
        raise Unsupported("nests its JSON too deeply", "flatten its extras") from None
    if not isinstance(doc, dict):
        raise BadFile("the JSON is not an object")
    return doc


# ------------------------------------------------------------------------ typed access


def _kind(value) -> str:
    if isinstance(value, bool):
        return "a boolean"
    return {dict: "an object", list: "a list", str: "a string", type(None): "null"}.get(
        type(value), "a number"
    )


def obj(value, path: str) -> dict:
    """`value` as a JSON object."""
    if not isinstance(value, dict):
        raise BadFile(f"{path} is {_kind(value)} ({quote(value, 40)}), not an object")
    return value


def arr(value, path: str) -> list:
    """`value` as a JSON list."""
    if not isinstance(value, list):
        raise BadFile(f"{path} is {_kind(value)} ({quote(value, 40)}), not a list")
    return value


def field(parent: dict, key: str, path: str, kind, default=None):
    """parent[key] checked by `kind` (`obj`, `arr`, `string`, ...) under the path
    `path.key`, or `default` when the key is absent."""
    if key not in parent:
        return default
    return kind(parent[key], f"{path}.{key}" if path else key)


def string(value, path: str) -> str:
    if not isinstance(value, str):
        raise BadFile(f"{path} is {_kind(value)} ({quote(value, 40)}), not a string")
    return value


def integer(value, path: str, hi: int = 1 << 62, lo: int = 0) -> int:
    """A JSON integer in lo..hi: JSON also gives floats (1.5, 1e400 = Infinity, NaN),
    booleans and strings, which `int()` would round, overflow on, or take as 0/1."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise BadFile(f"{path} is {quote(value)}, not an integer in {lo}..{hi}")
    return value


def number(value, path: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """A finite JSON number in lo..hi."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadFile(f"{path} is {_kind(value)} ({quote(value, 40)}), not a number")
    if not math.isfinite(value):
        raise BadFile(f"{path} is {value}, a non-finite number")
    if not lo <= value <= hi:
        raise BadFile(f"{path} is {value:g}, outside {lo:g}..{hi:g}")
    return float(value)


def numbers(value, path: str, count: int) -> list[float]:
    """A list of exactly `count` finite numbers (a matrix, a translation, a factor)."""
    items = arr(value, path)
    if len(items) != count:
        raise BadFile(f"{path} has {len(items)} numbers, not {count}")
    for i, item in enumerate(items):
        if isinstance(item, int | float) and not isinstance(item, bool):
            if not math.isfinite(item):
                raise BadFile(f"{path}[{i}] is {item}: a non-finite {path.rsplit('.', 1)[-1]}")
        else:
            number(item, f"{path}[{i}]")
    return [float(x) for x in items]


def index(value, path: str, doc: dict, table: str) -> int:
    """A JSON index into the document's top-level list `table` (no negative indexing)."""
    items = doc.get(table)
    if not isinstance(items, list) or not items:
        raise BadFile(f"{path} is {quote(value)}, but the file has no {table}")
    return integer(value, path, len(items) - 1)


def item(doc: dict, table: str, i: int) -> dict:
    """doc[table][i] (an index checked by `index`) as an object."""
    return obj(doc[table][i], f"{table}[{i}]")
