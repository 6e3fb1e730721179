"""Converged bench references on disk, read as data from strangers.

A cache folder may be shared, copied from another machine, truncated by a full disk or
edited by hand, so an entry is used only when everything about it checks out: the file is
a regular file no larger than the image it must hold, a zip archive (`np.savez`) whose two
members are exactly `image` (float32, the scene's height x width x 3, finite) and `meta`
(JSON text: the cache format, the key's parts, spp, RMSE), and the key's parts equal the
ones asked for (scene hash, size, mode, plan, variant, versions). Array headers are parsed
before any data is read, so a header that claims a billion pixels allocates nothing. Any
other entry is a miss whose reason `get` returns: the reference is rendered again and the
entry replaced. Nothing in an entry can stop the process.
"""

from __future__ import annotations

import ast
import hashlib
import json
import math
import os
import zipfile
from pathlib import Path

import numpy as np

from nmcompare.core.errors import UserError, cut
from nmcompare.io import inputs
from nmcompare.io.outputs import atomic_write

CACHE_FORMAT = 2
"""Bumped when an entry's layout changes; entries of another format are misses."""
MAX_META_BYTES = 1 << 20
MAX_REFERENCE_SPP = 1 << 40
"""The most samples a reference records (`bench.reference_passes` plans far fewer)."""
_NPY_SLACK = 4096  # an .npy member's header and padding, beyond its pixels


def default_cache_dir() -> Path:
    try:
        import platformdirs

        return Path(platformdirs.user_cache_dir("nmcompare"))
    except ImportError:
        return Path.home() / ".cache" / "nmcompare"


class BadEntry(Exception):
    """Why a cache entry is not used (a phrase)."""


class ReferenceCache:
    """Converged images on disk, one `.npz` per key; `rendered` and `hits` count lookups,
    `refused` the entries that were there but not usable."""

    def __init__(self, folder: str | Path | None = None):
        if folder is not None and str(folder).strip() == "":
            raise UserError(
                "--cache is empty; name a folder for the reference cache, for example "
                "--cache ~/.cache/nmcompare, or leave the flag out for that default."
            )
        self.folder = Path(folder) if folder is not None else default_cache_dir()
        self.folder = self.folder / "references"
        self.rendered = 0
        self.hits = 0
        self.refused = 0

    def check(self) -> None:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise UserError(
                f"The reference cache folder '{self.folder}' cannot be created "
                f"({err.strerror}); choose another with --cache DIR."
            ) from None
        if not os.access(self.folder, os.W_OK):
            raise UserError(
                f"The reference cache folder '{self.folder}' is not writable; choose another "
                "with --cache DIR."
            )

    @staticmethod
    def key(parts: dict) -> str:
        return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:32]

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def get(
        self, key: str, spp: int, parts: dict | None = None, shape: tuple | None = None
    ) -> tuple[np.ndarray, dict] | str | None:
        """The cached image and its facts if a valid entry of at least `spp` samples is
        there; None when there is no entry; else why the entry is not used (a phrase).
        `parts` (the key's parts) and `shape` (height, width, 3) are what the entry must
        record and hold."""
        path = self.path(key)
        try:
            image, meta = read_entry(path, shape)
            check_meta(meta, parts)
        except FileNotFoundError:
            return None
        except BadEntry as bad:
            self.refused += 1
            return str(bad)
        if meta["spp"] < spp:
            return f"it holds {meta['spp']} spp, fewer than the {spp} needed"
        self.hits += 1
        return image, meta

    def put(self, key: str, image: np.ndarray, meta: dict, parts: dict | None = None) -> None:
        record = {**meta, "format": CACHE_FORMAT, "parts": parts}
        image = np.ascontiguousarray(image, dtype=np.float32)

        def write(temp):
            with open(temp, "wb") as f:
                np.savez(f, image=image, meta=np.array(json.dumps(record)))

        atomic_write(self.path(key), write, flag="--cache")


def read_entry(path: Path, shape: tuple | None) -> tuple[np.ndarray, dict]:
    """(image, meta) of an entry, or `BadEntry`; FileNotFoundError when there is none."""
    try:
        inputs.check_regular(path)  # a FIFO named like an entry must not block np.load
        size = os.stat(path).st_size
    except FileNotFoundError:
        raise
    except OSError as err:
        raise BadEntry(f"it is {getattr(err, 'kind', None) or err.strerror}") from None
    image_bytes = 4 * math.prod(shape) if shape else None
    if image_bytes is not None and size > image_bytes + MAX_META_BYTES + 4 * _NPY_SLACK:
        raise BadEntry(f"it is {size} bytes, more than an image of {shape} needs")
    try:
        with zipfile.ZipFile(path) as archive:
            members = {info.filename: info for info in archive.infolist()}
            if set(members) != {"image.npy", "meta.npy"}:
                raise BadEntry(f"it holds {cut(sorted(members), 60)}, not image and meta")
            image = _read_npy(archive, members["image.npy"], np.dtype("<f4"), shape)
            meta_array = _read_npy(archive, members["meta.npy"], None, (), MAX_META_BYTES)
    except BadEntry:
        raise
    except Exception as err:  # zipfile's many ways to refuse an archive (BadZipFile, an
        # unknown compression's NotImplementedError, struct.error, ...): all one miss
        what = f"{type(err).__name__}: {err}"
        raise BadEntry(f"it is not a readable .npz archive ({cut(what, 60)})") from None
    if meta_array.dtype.kind != "U":
        raise BadEntry("its meta is not text")
    try:
        meta = json.loads(str(meta_array[()]))
    except (ValueError, RecursionError):
        raise BadEntry("its meta is not JSON") from None
    if not np.isfinite(image).all():
        raise BadEntry("its image holds NaN or infinite values")
    return image, meta


def _read_npy(archive, info, dtype, shape, limit=None) -> np.ndarray:
    """One .npy member, its header checked before its data is read: `dtype` and `shape`
    (None: any), and the member no larger than the data the header declares."""
    most = limit if limit is not None else None if shape is None else 4 * math.prod(shape)
    if most is not None and info.file_size > most + _NPY_SLACK:
        raise BadEntry(f"its {info.filename} member is {info.file_size} bytes, too large")
    with archive.open(info) as member:
        head = member.read(min(info.file_size, _NPY_SLACK))
        header = _npy_header(head)
        found_shape, fortran, found_dtype = header["shape"], header["fortran"], header["dtype"]
        if dtype is not None and found_dtype != dtype:
            raise BadEntry(f"its {info.filename} is {found_dtype}, not {dtype}")
        if shape is not None and tuple(found_shape) != tuple(shape):
            raise BadEntry(f"its {info.filename} is {tuple(found_shape)}, not {tuple(shape)}")
        if found_dtype.hasobject or fortran:
            raise BadEntry(f"its {info.filename} is not a plain array")
        nbytes = math.prod(found_shape) * found_dtype.itemsize
        if nbytes > info.file_size:
            raise BadEntry(f"its {info.filename} is truncated")
        data = head[header["offset"] :] + member.read(nbytes)
    if len(data) < nbytes:
        raise BadEntry(f"its {info.filename} is truncated")
    return np.frombuffer(data[:nbytes], found_dtype).reshape(found_shape).copy()


def _npy_header(head: bytes) -> dict:
    """Shape, dtype, order and data offset of an .npy file's first bytes (its header)."""
    if head[:6] != b"\x93NUMPY" or len(head) < 10:
        raise BadEntry("a member is not an .npy array")
    major = head[6]
    if major == 1:
        length, start = int.from_bytes(head[8:10], "little"), 10
    elif major in (2, 3):
        length, start = int.from_bytes(head[8:12], "little"), 12
    else:
        raise BadEntry(f"a member is an .npy array of version {major}")
    if start + length > len(head):
        raise BadEntry("a member's .npy header is truncated")
    try:
        fields = ast.literal_eval(head[start : start + length].decode("latin1"))
        shape = tuple(int(n) for n in fields["shape"])
        dtype = np.dtype(fields["descr"])
        fortran = bool(fields["fortran_order"])
    except (ValueError, SyntaxError, KeyError, TypeError, MemoryError, RecursionError):
        raise BadEntry("a member's .npy header is malformed") from None
    if any(n < 0 for n in shape):
        raise BadEntry("a member's .npy header is malformed")
    return {"shape": shape, "dtype": dtype, "fortran": fortran, "offset": start + length}


def check_meta(meta, parts: dict | None) -> None:
    """`BadEntry` unless `meta` is this format's record of the entry asked for."""
    if not isinstance(meta, dict):
        raise BadEntry("its meta is not a record")
    if meta.get("format") != CACHE_FORMAT:
        raise BadEntry(f"it was written in cache format {cut(meta.get('format'), 20)}, not "
                       f"{CACHE_FORMAT}")  # fmt: skip
    if parts is not None and meta.get("parts") != json.loads(json.dumps(parts)):
        raise BadEntry("it records another scene, size, mode, plan or version than its name")
    spp = meta.get("spp")
    if isinstance(spp, bool) or not isinstance(spp, int) or not 1 <= spp <= MAX_REFERENCE_SPP:
        raise BadEntry(f"its spp {cut(spp, 30)} is not a whole number from 1 to 2^40")
    for name in ("rmse", "predicted_rmse"):
        value = meta.get(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BadEntry(f"its {name} {cut(value, 30)} is not a number")
        if not (math.isfinite(value) and value >= 0):
            raise BadEntry(f"its {name} {cut(value, 30)} is not a finite number of 0 or more")
