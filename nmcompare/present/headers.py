"""Header values of the outputs a report page reads, each checked for its type.

The EXR headers and JSON files in a folder may come from anyone (a file passed on, a
folder shared), so every value the page shows is read through a function here that checks
its type. A value of the wrong type (`nmcompare.seconds.flat = "fast"`, a `machine`
record without `cores`) is left out, and a `Notes` line says which file, which key and
why, for the page to show; the rest of the page is built as usual.
"""

from __future__ import annotations

import json
import re

from nmcompare.core.errors import cut

MODE_NAME = re.compile(r"[A-Za-z0-9_]{1,64}")
"""What a mode name in a header may be: the registry's names are all of this form."""
EXR_PREFIX = "nmcompare."
MACHINE_FIELDS = {"system": str, "cpu": str, "cores": int, "python": str}
MACHINE_OPTIONAL = {"drjit_threads": int}


class Notes(list):
    """One sentence per value left out of the page."""

    def skip(self, file: str, key: str, why: str, left: str = "it", header: bool = True) -> None:
        what = label(file, key) if header else key
        self.append(f"{file}: {cut(what, 60)} {why}; {left} is left out.")


def label(file: str, key: str) -> str:
    """A header key as the EXR file names it (`nmcompare.seconds.flat`)."""
    if file.endswith(".exr") and not key.startswith(EXR_PREFIX):
        return EXR_PREFIX + key
    return key


def text(meta: dict, key: str, file: str, notes: Notes, default: str = "") -> str:
    """A header value shown as text: a string, or a plain number (spp, seed)."""
    if key not in meta:
        return default
    value = meta[key]
    if isinstance(value, str):
        return value
    if isinstance(value, int | float) and not isinstance(value, bool):
        return str(value)
    notes.skip(file, key, f"is a {type(value).__name__}, not text")
    return default


def number(meta: dict, key: str, file: str, notes: Notes) -> float | None:
    """A header value that must be a finite or non-finite real number (not text)."""
    if key not in meta:
        return None
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        notes.skip(file, key, f"is {cut(repr(value), 40)}, not a number")
        return None
    return float(value)


def json_value(meta: dict, key: str, file: str, notes: Notes, left: str = "it"):
    """A header value holding JSON text, parsed; None (and a note) when it is not."""
    if key not in meta:
        return None
    value = meta[key]
    if not isinstance(value, str):
        notes.skip(file, key, f"is a {type(value).__name__}, not JSON text", left)
        return None
    try:
        return json.loads(value)
    except (ValueError, RecursionError):
        notes.skip(file, key, "is not valid JSON", left)
        return None


def machine(value, file: str, key: str, notes: Notes) -> dict | None:
    """The `machine` record (system, cpu, cores, python, optional drjit_threads) with
    each field's type checked, or None (and a note) when any is missing or wrong; an
    optional field that is absent is None (the page's template reads every field)."""
    if value is None:
        return None
    if not isinstance(value, dict):
        notes.skip(file, key, "is not a record of system, cpu, cores and python")
        return None
    out = {}
    for name, kind in {**MACHINE_FIELDS, **MACHINE_OPTIONAL}.items():
        field = value.get(name)
        if field is None and name in MACHINE_OPTIONAL:
            out[name] = None
            continue
        if field is None:
            notes.skip(file, key, f"lacks {name}")
            return None
        if not _is(field, kind):
            notes.skip(file, key, f"has {name} {cut(repr(field), 30)}, not {_KINDS[kind]}")
            return None
        out[name] = field
    return out


def versions(meta: dict, file: str, notes: Notes, prefix: str = "version.") -> dict[str, str]:
    """`version.<package>` header values that are text."""
    out = {}
    for key, value in meta.items():
        if isinstance(key, str) and key.startswith(prefix):
            if isinstance(value, str):
                out[key[len(prefix) :]] = value
            else:
                notes.skip(file, key, f"is a {type(value).__name__}, not text")
    return out


def mode_names(value: str, file: str, key: str, notes: Notes) -> list[str]:
    """The comma-separated mode names of a header; a name that is not a plain identifier
    (`<!--<script>`) is left out with a note."""
    names = []
    for name in value.split(","):
        if not name:
            continue
        if MODE_NAME.fullmatch(name):
            names.append(name)
        else:
            notes.skip(file, f"{key} entry {name!r}", "is not a mode name")
    return names


_KINDS = {int: "a whole number of 0 or more", str: "text"}


def _is(value, kind) -> bool:
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0
    return isinstance(value, kind)
