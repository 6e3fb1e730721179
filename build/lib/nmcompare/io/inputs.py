"""Reading files that come from strangers: regular files only, bounded reads, and asset
URIs kept inside the asset's own folder.

A FIFO would block `open` forever and `/dev/zero` would fill memory, so a file is opened
without blocking, checked with `fstat` to be a regular file, and read up to a limit. A
glTF buffer URI such as `../../etc/passwd` or `file:///etc/passwd` would read a file the
asset's author chose on the user's machine; `confined` refuses any URI that resolves
(after percent-decoding, symlinks followed) outside the asset's folder, unless the
environment variable `NMCOMPARE_ALLOW_OUTSIDE_URIS=1` allows it explicitly.
"""

from __future__ import annotations

import contextlib
import os
import stat
import sys
import tempfile
import urllib.parse
from collections.abc import Iterator
from pathlib import Path

ALLOW_OUTSIDE_ENV = "NMCOMPARE_ALLOW_OUTSIDE_URIS"


class NotRegular(OSError):
    """The path exists but is not a regular file; `kind` says what it is."""

    def __init__(self, kind: str):
        super().__init__(f"it is {kind}, not a regular file")
        self.kind = kind


class TooLarge(OSError):
    def __init__(self, size: int, limit: int):
        super().__init__(f"it holds more than {limit} bytes")
        self.size, self.limit = size, limit


def kind_of(mode: int) -> str:
    """What a non-regular file is, in words ('a directory', 'a FIFO', ...)."""
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def describe_path(path: Path) -> str | None:
    """None for a regular file (links followed), else what the path is ('missing', ...)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"unreadable ({exc.strerror})"
    return None if stat.S_ISREG(mode) else kind_of(mode)


def read_regular(path: str | Path, limit: int | None = None, length: int | None = None) -> bytes:
    """The bytes of a regular file: raises `NotRegular` (never blocks on a FIFO),
    `TooLarge` past `limit` bytes (checked by `fstat` and by reading at most limit + 1),
    or another `OSError`. `length`: read only the first `length` bytes."""
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise NotRegular(kind_of(info.st_mode))
        if limit is not None and info.st_size > limit:
            raise TooLarge(info.st_size, limit)
        want = info.st_size if length is None else min(length, info.st_size)
        if limit is not None:
            want = min(want, limit) + 1  # a file that grows past the limit is still caught
        chunks, got = [], 0
        while got < want:
            chunk = os.read(fd, min(want - got, 1 << 24))
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
        data = b"".join(chunks)
    finally:
        os.close(fd)
    if limit is not None and len(data) > limit:
        raise TooLarge(len(data), limit)
    return data if length is None else data[:length]


def data_uri(uri: str) -> tuple[str, bytes]:
    """(media type, bytes) of a base64 `data:` URI (glTF buffers and images); ValueError
    with what is wrong, for the caller to name its key."""
    import base64

    head, _, payload = uri.partition(",")
    if not head.endswith(";base64"):
        raise ValueError("a data: URI that is not base64")
    try:
        return head[5:].split(";")[0], base64.b64decode(payload, validate=True)
    except ValueError:
        raise ValueError("a bad base64 data: URI") from None


def confined(folder: Path, uri: str) -> Path:
    """The file a relative URI names inside `folder`; `ValueError` (a phrase) for an
    absolute path, a scheme (`file:`, `http:`) or a path that leaves the folder."""
    decoded = urllib.parse.unquote(uri)
    allowed = os.environ.get(ALLOW_OUTSIDE_ENV) == "1"
    scheme = urllib.parse.urlsplit(uri).scheme
    if scheme and len(scheme) > 1:  # 'c:' is a Windows drive, handled as absolute below
        if not allowed or scheme != "file":
            raise ValueError(f"the URI scheme '{scheme}:' is not read (only relative paths)")
        decoded = urllib.parse.unquote(urllib.parse.urlsplit(uri).path)
    target = Path(decoded)
    if allowed:
        return (folder / target).resolve()
    if target.is_absolute() or decoded.startswith(("/", "\\")) or ":" in decoded[:3]:
        raise ValueError("it is an absolute path; asset URIs must be relative to the asset")
    base = folder.resolve()
    resolved = (base / target).resolve()
    if not resolved.is_relative_to(base):
        raise ValueError(
            f"it resolves to '{resolved}', outside the asset's folder '{base}' "
            f"(set {ALLOW_OUTSIDE_ENV}=1 to allow that)"
        )
    return resolved


class CapturedOutput:
    """What a C library printed on the process's stdout and stderr inside `quiet()`."""

    text = ""

    @property
    def first_line(self) -> str:
        lines = [line.strip() for line in self.text.splitlines() if line.strip()]
        return lines[0] if lines else ""


@contextlib.contextmanager
def quiet() -> Iterator[CapturedOutput]:
    """Capture file descriptors 1 and 2 for the block.

    OpenEXR's C library prints its own complaints about a corrupt file straight to the
    process's stdout and stderr, around the one sentence nmcompare prints; the caller
    folds the first captured line into that sentence instead.
    """
    captured = CapturedOutput()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no such descriptors (an embedding host): nothing to capture
        yield captured
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            captured.text = sink.read(4096).decode("utf-8", errors="replace")
