"""A glTF's bytes, read only where they are used: the JSON (of a .gltf, or a GLB's JSON
chunk) whole, every buffer lazily, as the byte ranges its accessors and images name.

Why: a GLB's BIN chunk and an external .bin can be far larger than what the meshes use (a
600 MiB buffer of which 140 bytes are read, a GLB padded to 1.5 GiB); reading them whole
costs their size in memory and, under an address-space limit, fails outright. A range is
read with `os.pread` from a file opened without blocking and checked to be a regular file
(as `nmcompare.io.inputs.read_regular` does), so a FIFO is refused, never waited on. Not a
memory map: a map of a 1.5 GiB file takes 1.5 GiB of address space too.
"""

from __future__ import annotations

import os
import stat
import struct
from pathlib import Path

from nmcompare.core.errors import quote
from nmcompare.io import gltf_json as J
from nmcompare.io import inputs
from nmcompare.io.parsed import BadFile

_GLB_JSON, _GLB_BIN = 0x4E4F534A, 0x004E4942
_MAX_CHUNKS = 1024  # chunk headers looked at before giving up on finding JSON and BIN


def _open(path: Path) -> tuple[int, int]:
    """(descriptor, size) of a regular file, opened without blocking (`NotRegular` else)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise inputs.NotRegular(inputs.kind_of(info.st_mode))
    except BaseException:
        os.close(fd)
        raise
    return fd, info.st_size


def _pread(fd: int, start: int, size: int) -> bytes:
    chunks, got = [], 0
    while got < size:
        chunk = os.pread(fd, min(size - got, 1 << 26), start + got)
        if not chunk:
            break
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


class Buffer:
    """One glTF buffer: bytes in memory (a `data:` URI) or `length` bytes of a file from
    byte `start` (an external .bin, a GLB's BIN chunk), read range by range."""

    def __init__(self, label: str, length: int, data=None, path: Path | None = None, start=0):
        self.label, self.length, self.data, self.path, self.start = label, length, data, path, start

    def read(self, offset: int, size: int) -> bytes | memoryview:
        """Bytes offset .. offset + size (checked against the buffer's length)."""
        if offset + size > self.length:
            raise BadFile(
                f"a range of {size} bytes at byte {offset} runs past the end of {self.label} "
                f"({self.length} bytes)"
            )
        if self.data is not None:
            return memoryview(self.data)[offset : offset + size]
        try:
            fd, _ = _open(self.path)
            try:
                data = _pread(fd, self.start + offset, size)
            finally:
                os.close(fd)
        except OSError as exc:
            raise BadFile(
                f"cannot read {self.label} {quote(str(self.path))} ({exc.strerror or exc})"
            ) from None
        if len(data) != size:
            raise BadFile(f"{self.label} {quote(str(self.path))} was cut short while being read")
        return data


def read_document(path: Path, binary: bool) -> tuple[dict, Buffer | None]:
    """(JSON document, the GLB's BIN chunk or None): only the JSON is read. `OSError`
    (`inputs.NotRegular` for a FIFO or folder) for the file itself, `BadFile` for its
    content."""
    if not binary:
        return J.load_json(inputs.read_regular(path)), None
    fd, size = _open(path)
    try:
        head = _pread(fd, 0, 12)
        if head[:4] != b"glTF":
            raise BadFile("no 'glTF' magic at the start")
        if len(head) < 12 or size < 20:
            raise BadFile("the file is too short")
        version, length = struct.unpack_from("<II", head, 4)
        if version != 2:
            raise BadFile(f"GLB version {version}, only version 2 is supported")
        end, pos, js, binary_chunk = min(length, size), 12, None, None
        for _ in range(_MAX_CHUNKS):
            if pos + 8 > end or (js is not None and binary_chunk is not None):
                break
            clen, ctype = struct.unpack("<II", _pread(fd, pos, 8))
            if pos + 8 + clen > size:
                raise BadFile(
                    f"the chunk at byte {pos} declares {clen} bytes, past the file's end "
                    f"({size} bytes): the file is cut short"
                )
            if ctype == _GLB_JSON and js is None:
                js = _pread(fd, pos + 8, clen)
            elif ctype == _GLB_BIN and binary_chunk is None:
                binary_chunk = Buffer("the GLB BIN chunk", clen, path=path, start=pos + 8)
            pos += 8 + clen
    finally:
        os.close(fd)
    if js is None:
        raise BadFile("no JSON chunk")
    return J.load_json(js), binary_chunk


def buffers(doc: dict, path: Path, glb_bin: Buffer | None) -> list[Buffer]:
    """Every buffer the document declares, none of it read yet (a `data:` URI aside): its
    file is opened to check that it is a regular file holding `byteLength` bytes."""
    out = []
    for i, buf in enumerate(J.field(doc, "buffers", "", J.arr, [])):
        where = f"buffers[{i}]"
        buf = J.obj(buf, where)
        length = J.integer(buf.get("byteLength"), f"{where}.byteLength")
        uri = J.field(buf, "uri", where, J.string)
        if uri is None:
            if i != 0 or glb_bin is None:
                raise BadFile(f"{where} has no uri and there is no GLB BIN chunk")
            if glb_bin.length < length:
                raise BadFile(
                    f"{where}.byteLength is {length}, but the GLB BIN chunk holds only "
                    f"{glb_bin.length} bytes"
                )
            out.append(Buffer(where, length, path=path, start=glb_bin.start))
            continue
        if uri.startswith("data:"):
            try:
                _, blob = inputs.data_uri(uri)
            except ValueError as exc:
                raise BadFile(f"{where} has {exc}") from None
            if len(blob) < length:
                raise BadFile(f"{where} is shorter than its byteLength ({len(blob)} < {length})")
            out.append(Buffer(where, length, data=blob))
            continue
        try:
            target = inputs.confined(path.parent, uri)
        except (ValueError, RuntimeError) as exc:  # RuntimeError: a symlink loop
            raise BadFile(f"{where}.uri {quote(uri)} is refused: {exc}") from None
        try:
            fd, size = _open(target)
            os.close(fd)
        except OSError as exc:
            raise BadFile(
                f"cannot read {where} {quote(str(target))} ({exc.strerror or exc})"
            ) from None
        if size < length:
            raise BadFile(f"{where} {quote(uri)} holds {size} bytes, less than its byteLength")
        out.append(Buffer(f"{where} ({uri})", length, path=target))
    return out
