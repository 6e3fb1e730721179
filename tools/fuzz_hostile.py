"""The fuzzer's structure-aware generators beyond the scene's inputs (tools/fuzz.py loads this):

- file-system placements: what a stranger leaves where nmcompare reads or writes (a link
  out of the output folder onto a victim file, a link loop, a FIFO, a folder or a device
  where a file goes, a read-only or a full output folder, what a killed run left behind);
- bench caches: a valid reference entry (`nmcompare.checks.reference_cache`) mutated at the
  level of its zip members, .npy headers and JSON meta, looked up through the cache API
  (fast: nothing renders) or, rarely, by `bench` itself at the key it really uses;
- report inputs: the outputs `nmcompare report` reads (a render and a validate EXR, bench,
  stress and furnace JSON, assets.jsonl), made here without Mitsuba and mutated at the
  level of EXR header values and channels and JSON fields;
- signals at chosen moments of a run: at a named point (`NMCOMPARE_TEST_SIGNAL_AT`: while a
  shader is traced inside a Mitsuba pass, after a file is staged, between renames, after
  the commit) or after a random delay.

A case stays a description rebuilt exactly from its seeds (`Special` marks a file-system
entry that is not a plain file). The glTF reader's field-level generators live in
tools/fuzz_gltf.py (`make(family, seed)`), drawn by tools/fuzz.py as cases of their own.
"""

from __future__ import annotations

import io
import json
import os
import random
import shutil
import signal
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parent
LOCK_NAME = ".nmcompare.lock"
VICTIM = "victim.txt"
VICTIM_TEXT = b"a file of the user's, outside the output folder\n"
DEAD_PID = "4194303"  # above Linux's default pid_max: no such process
SHAPE = (16, 16, 3)
PARTS = {
    "scene": "0" * 64, "size": [16, 16], "mode": "flat", "plan": "auto", "variant": "llvm_ad_rgb",
    "versions": {"nmcompare": "x", "mitsuba": "x", "drjit": "x"},
}  # fmt: skip
CACHE_KEY = "0123456789abcdef0123456789abcdef"
REPORT_FILES = ("fz.exr", "fz.validate.exr", "bench.json", "stress.json", "furnace.json",
                "assets.jsonl")  # fmt: skip
HOOK_POINTS = {
    "render": ("lock", "temporary", "trace", "stage:fz.exr", "stage:fz.png", "staged",
               "renamed:1", "committed"),
    "validate": ("lock", "temporary", "trace", "stage:fz.validate.exr", "staged", "renamed:1",
                 "committed"),
    "report": ("lock", "temporary", "stage:index.html", "staged", "committed"),
    "bench": ("lock", "trace", "stage:bench.json", "staged", "committed"),
}  # fmt: skip
SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


@dataclass(frozen=True)
class Special:
    """A file-system entry that is not a plain file: "fifo", "folder", "loop" (a link to
    itself), "link:<target>"; for the output folder itself "readonly" or "full"."""

    kind: str


# ------------------------------------------------------------------------ placements


def placement(files: dict, rng: random.Random, command: str, inputs: list[str]) -> str:
    """Put one hostile entry into `files` (in place); returns what it did."""
    kind = rng.choice(["link-out", "loop", "fifo", "folder", "device", "readonly", "full",
                       "stale", "link-out", "loop", "fifo"])  # fmt: skip
    outputs = {
        "render": ["out/fz.exr", "out/fz.png", "out/.nmcompare.lock"],
        "validate": ["out/fz.validate.exr", "out/fz.validate.tbn.png", "out/.nmcompare.lock"],
        "report": ["out/index.html", "out/.nmcompare.lock", *(f"out/{n}" for n in REPORT_FILES)],
        "bench": ["out/bench.json", "out/.nmcompare.lock", f"cache/references/{CACHE_KEY}.npz"],
        "cache": [f"cache/references/{CACHE_KEY}.npz"],
    }[command]
    if kind == "readonly":
        files["out/"] = Special("readonly")
        return "placement: the output folder read-only"
    if kind == "full":
        files["out/"] = Special("full")
        return "placement: the output folder full"
    if kind == "stale":
        files["out/.nmcompare.lock"] = f"{DEAD_PID}\n".encode()
        files[f"out/.nmcompare-staging-{DEAD_PID}-ab12/x/part.json"] = b"{}"
        files["out/.fz.ab12cd34.exr.tmp"] = b"half an exr"
        return "placement: a killed run's lock, staging folder and temporary"
    target = rng.choice(outputs + [name for name in inputs if name in files] * 2)
    if kind == "link-out":
        depth = target.count("/")
        files[target] = Special("link:" + "../" * depth + VICTIM)
    elif kind == "device":
        files[target] = Special("link:" + rng.choice(["/dev/zero", "/dev/null", "/dev/urandom"]))
    else:
        files[target] = Special(kind)
    return f"placement: {target} is {files[target].kind}"


def write_special(path: Path, special: Special) -> None:
    if special.kind == "fifo":
        os.mkfifo(path)
    elif special.kind == "folder":
        path.mkdir(exist_ok=True)
    elif special.kind == "loop":
        path.symlink_to(path.name)
    elif special.kind.startswith("link:"):
        path.symlink_to(special.kind[len("link:") :])


def full_mount(folder: Path) -> bool:
    """Mount a 64 KiB tmpfs on `folder` and fill it (root only); False where not allowed."""
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True
    )
    return done.returncode == 0


def fill(folder: Path) -> None:
    fd = os.open(folder / ".filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)


def release(folder: Path) -> None:
    """Undo what `write_case_dir` did to a case folder that rmtree cannot (mounts, modes)."""
    out = folder / "out"
    if os.path.ismount(out):
        subprocess.run(["umount", "-l", str(out)], capture_output=True)
    if out.is_dir() and not out.is_symlink():
        os.chmod(out, 0o755)


# ------------------------------------------------------------------------ bench caches


def npy(array: np.ndarray, header: dict | None = None) -> bytes:
    """An .npy file of `array`, its header dict replaced by `header` where given."""
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, array, allow_pickle=False)
    data = buffer.getvalue()
    if header is None:
        return data
    length = int.from_bytes(data[8:10], "little")
    text = repr(header).encode("latin1")
    text += b" " * (-(len(text) + 11) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text + data[10 + length :]


def cache_entry(rng_seeds: list[int], parts=PARTS, shape=SHAPE) -> bytes:
    """A reference entry as `ReferenceCache.put` writes it, then the mutations whose seeds
    are given (a miss must say why, never raise, abort or allocate what a header claims)."""
    from_fuzz = _fuzz()
    image = np.full(shape, 0.25, np.float32)
    parts = json.loads(json.dumps(parts))  # a copy: mutations must not reach PARTS itself
    meta = {"spp": 4096, "rmse": 0.001, "predicted_rmse": 0.001, "format": 2, "parts": parts}
    members = {"image.npy": npy(image), "meta.npy": npy(np.array(json.dumps(meta)))}
    whole_bytes = []
    for seed in rng_seeds:
        rng = random.Random(seed)
        op = rng.randrange(7)
        if op == 0:  # a value of the meta record
            from_fuzz._tree_mutate(meta, rng, [*from_fuzz.EXTREMES, 1e9, 2**41, "k"])
            members["meta.npy"] = npy(np.array(json.dumps(meta)))
        elif op == 1:  # the image's .npy header: shape, dtype, order
            header = {"descr": "<f4", "fortran_order": False, "shape": shape}
            key = rng.choice(list(header))
            header[key] = rng.choice({
                "descr": ["<f8", "<f2", "|O", "<i4", "|U8", ">f4", "bogus"],
                "fortran_order": [True, 1, "no"],
                "shape": [(3, 5, 3), (10**6, 10**6, 3), (-1, 16, 3), (16, 16), (0, 16, 3),
                          (16, 16, 3, 1), (2**62, 2, 3)],
            }[key])  # fmt: skip
            members["image.npy"] = npy(image, header)
        elif op == 2:  # the image's values
            bad = image.copy()
            bad.flat[rng.randrange(bad.size)] = rng.choice([np.nan, np.inf, -np.inf, -1.0])
            members["image.npy"] = npy(bad)
        elif op == 3:  # a member dropped, renamed or added
            name = rng.choice(list(members))
            what = rng.randrange(3)
            if what == 0:
                del members[name]
            elif what == 1:
                members["x" + name] = members.pop(name)
            else:
                members["extra.npy"] = npy(np.zeros(3))
        elif op == 4:  # the meta as something that is not JSON text
            members["meta.npy"] = npy(rng.choice([np.zeros(3), np.array("{not json"),
                                                  np.array(json.dumps([1, 2]))]))  # fmt: skip
        else:
            whole_bytes.append(rng)
    buffer = io.BytesIO()
    compression = zipfile.ZIP_STORED
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, data in members.items():  # a fixed date: a case is rebuilt byte for byte
            archive.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), data)
    data = buffer.getvalue()
    for rng in whole_bytes:
        data, _ = _fuzz()._bytes_mutate(data, rng)
    return data


def run_cache(folder: Path) -> dict:
    """The cache case: one lookup through the API; the verdict's problem, or None."""
    from nmcompare.checks.reference_cache import ReferenceCache

    cache = ReferenceCache(folder / "cache")
    found = cache.get(CACHE_KEY, 16, PARTS, SHAPE)
    if found is None or isinstance(found, str):
        if isinstance(found, str) and (len(found) > 300 or "\n" in found):
            return {"symptom": "long-message", "what": "a cache miss's reason is not short"}
        return {}
    image, _ = found
    if image.shape != SHAPE or image.dtype != np.float32 or not np.isfinite(image).all():
        return {"symptom": "bad-hit", "what": "a cache hit with a bad image"}
    return {}


def prepare_bench(folder: Path, case: dict) -> None:
    """Bench cases: the mutated entry at the key `bench` will look up (needs nmcompare)."""
    from nmcompare.checks import bench
    from nmcompare.scene.config import load_config

    seeds = case.get("cache_mutations") or []
    key, parts, shape = bench.reference_entry(load_config(folder / "scene.yaml"), "flat",
                                              bench.REF_PLAN, quick=True)  # fmt: skip
    target = folder / "cache" / "references" / f"{key}.npz"
    placed = folder / "cache" / "references" / f"{CACHE_KEY}.npz"
    if placed.exists() or placed.is_symlink():  # a placement: move it to the real key
        placed.rename(target)
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(cache_entry(seeds, parts, shape))


# ------------------------------------------------------------------------ report inputs

MACHINE = {"system": "Linux", "cpu": "x86_64", "cores": 2, "drjit_threads": 2, "python": "3.11"}
VERSIONS = {"version.nmcompare": "0.1", "version.mitsuba": "3.9.1", "version.drjit": "1.5.0"}


def _exr_bytes(channels: dict, header: dict) -> bytes:
    import OpenEXR

    fd, temp = tempfile.mkstemp(suffix=".exr")
    os.close(fd)
    try:
        head = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        head.update({f"nmcompare.{k}": v for k, v in header.items()})
        with OpenEXR.File(head, channels) as file:
            file.write(temp)
        return Path(temp).read_bytes()
    finally:
        os.unlink(temp)


def _exr_parts(data: bytes) -> tuple[dict, dict] | None:
    import OpenEXR

    fd, temp = tempfile.mkstemp(suffix=".exr")
    saved = [os.dup(1), os.dup(2)]  # OpenEXR prints its complaints about a mutated file
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    os.close(null)
    try:
        os.write(fd, data)
        os.close(fd)
        with OpenEXR.File(temp, separate_channels=True) as file:
            part = file.parts[0]
            channels = {n: np.array(c.pixels) for n, c in part.channels.items()}
            header = {
                k[len("nmcompare.") :]: v for k, v in part.header.items() if k.startswith("nmc")
            }
        return channels, header
    except Exception:
        return None
    finally:
        for fd_number, fd_saved in enumerate(saved, 1):
            os.dup2(fd_saved, fd_number)
            os.close(fd_saved)
        os.unlink(temp)


def render_exr() -> bytes:
    rng = np.random.default_rng(1)
    channels = {}
    for mode in ("flat", "tbn"):
        for c in "RGB":
            channels[f"{mode}.{c}"] = rng.random((8, 8), np.float32)
        for c in "XYZ":
            channels[f"{mode}.normal.{c}"] = rng.random((8, 8), np.float32)
    channels["object_id"] = np.ones((8, 8), np.uint32)
    header = {"spp": 1, "seed": 0, "max_depth": 2, "variant": "llvm_ad_rgb", "modes": "flat,tbn",
              "plan": "auto", "config": "name: fz\n", "config_path": "../scene.yaml",
              "seconds.flat": 0.1, "seconds.tbn": 0.2, "machine": json.dumps(MACHINE),
              **VERSIONS}  # fmt: skip
    return _exr_bytes(channels, header)


def _stats(value: float) -> dict:
    return {"pixels": 10, "mean": value, "p95": value, "p99": value, "max": value, "over": 0.0}


def validate_exr() -> bytes:
    rng = np.random.default_rng(2)
    channels = {f"{n}.normal.{c}": rng.random((8, 8), np.float32)
                for n in ("raster", "tbn") for c in "XYZ"}  # fmt: skip
    report = {
        "scene": "fz", "tolerance_deg": 0.5, "disagreeing": [],
        "modes": {"tbn": {"overall": _stats(0.1), "per_island": {"fz/island 0": _stats(0.1)},
                          "diagnosis": {}, "agrees": True, "policy_share": 0.0,
                          "undefined_normals": 0}},
        "shading_check": {"lights": "directional", "agrees": True, "pixels": 10,
                          "max_relative": 1e-7, "p99_relative": 1e-7},
    }  # fmt: skip
    header = {
        "tolerance_deg": 0.5, "report": json.dumps(report), "angles": "degrees",
        "config_path": "../scene.yaml", "machine": json.dumps(MACHINE), **VERSIONS,
    }  # fmt: skip
    return _exr_bytes(channels, header)


def report_seeds() -> dict[str, bytes]:
    """The outputs of every command, small and valid: `report out` builds a page of them."""
    bench = {
        "header": {"scene": "fz.yaml", "size": [8, 8], "spps": [1, 4], "seeds": 4, "quick": True,
                   "machine": MACHINE, "versions": {"nmcompare": "0.1"}},
        "tables": {
            "equal_time": {
                "seconds": [0.1, 1.0], "errors": {"flat/auto": [[0.1, ""], [0.05, "~"]]}
            },
            "equal_error": {"targets": [0.1], "seconds": {"flat/auto": [[0.2, ""]]}},
        },
        "references": [{"mode": "flat", "plan": "auto", "spp": 64, "rmse": 0.001,
                        "predicted_rmse": 0.001, "smallest_error": 0.01, "ratio": 0.1}],
    }  # fmt: skip
    stress = {
        "cases": [{"name": "grazing", "description": "a grazing view", "refused": None,
                   "results": [{"mode": "flat", "same_as": None, "nan": 0, "inf": 0,
                                "negative": 0, "fringe": 0.0, "max": 1.0,
                                "max_over_bound": 0.5, "seconds": 0.1}]}],
        "quick": True, "ok": True, "problems": [], "modes": ["flat"], "seconds": 1.0,
    }  # fmt: skip
    furnace = {
        "rows": [{"case": "tilt", "label": "tbn", "checked": True, "integrator": "furnace",
                  "mean": 0.9, "se": 0.01, "expected": 0.9, "min": 0.8, "max": 1.0}],
        "quick": True, "ok": True, "problems": [], "t": 4.0, "seconds": 1.0,
        "settings": {"width": 32, "spp": 4, "seeds": 16},
    }  # fmt: skip
    row = {"asset": "a.glb", "verdict": "agrees", "primitives": 1, "islands": 2,
           "worst": {"primitive": 0, "material": "m", "island": 1, "cause": "", "p99_deg": 0.1,
                     "mode": "tbn"},
           "coverage": {"triangles": 1.0, "islands_unchecked": 0}, "not_checked": [],
           "seconds": 1.0, "error": None}  # fmt: skip
    return {
        "out/fz.exr": render_exr(),
        "out/fz.validate.exr": validate_exr(),
        "out/bench.json": json.dumps(bench).encode(),
        "out/stress.json": json.dumps(stress).encode(),
        "out/furnace.json": json.dumps(furnace).encode(),
        "out/assets.jsonl": (json.dumps(row) + "\n").encode(),
    }


EXR_VALUES = [1, -1, 0.5, float("nan"), "", "fast", "<!--<script>", "</script>", "a,b,,c",
              "{", "[1, 2]", '{"cores": "two"}', '{"system": 1}', "x" * 3000]  # fmt: skip


def mutate_report_file(name: str, data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """One mutation of an output `report` reads, at the level of its structure where it can."""
    fuzz = _fuzz()
    roll = rng.random()
    if name.endswith(".exr") and roll < 0.75:
        parts = _exr_parts(data)
        if parts is not None:
            channels, header = parts
            op = rng.randrange(4)
            if op == 0 and header:  # a header value of another type or text
                key = rng.choice(sorted(header))
                header[key] = rng.choice(EXR_VALUES)
                what = f"header {key} = {str(header[key])[:30]!r}"
            elif op == 1 and header:
                key = rng.choice(sorted(header))
                value = header.get(key)
                try:
                    tree = json.loads(value) if isinstance(value, str) else None
                except ValueError:
                    tree = None
                if isinstance(tree, dict | list) and tree:
                    what = f"header {key}: " + fuzz._tree_mutate(tree, rng, fuzz.EXTREMES)
                    header[key] = json.dumps(tree)
                else:
                    del header[key]
                    what = f"header {key} deleted"
            elif op == 2 and channels:  # a channel dropped or renamed
                key = rng.choice(sorted(channels))
                value = channels.pop(key)
                if rng.random() < 0.5:
                    new = rng.choice(["<!--<script>.R", "x", "tbn.R.R", "raster.normal.W"])
                    channels[new] = value
                what = f"channel {key} dropped or renamed"
            else:  # a new mode named in the header, with its layers
                mode = rng.choice(["<!--<script>", "a b", "ok_mode", "</script>"])
                for c in "RGB":
                    channels[f"{mode}.{c}"] = np.zeros((8, 8), np.float32)
                header["modes"] = f"{mode}," + str(header.get("modes", ""))
                what = f"mode {mode!r} added"
            try:
                return _exr_bytes(channels, header), what
            except Exception:  # OpenEXR refused what we made: fall back to bytes
                pass
    if name.endswith((".json", ".jsonl")) and roll < 0.8:
        try:
            lines = data.decode().splitlines() or ["{}"]
            k = rng.randrange(len(lines))
            tree = json.loads(lines[k])
        except (ValueError, RecursionError):  # an earlier mutation broke it: bytes, then
            return fuzz._bytes_mutate(data, rng)
        if isinstance(tree, dict | list) and tree:
            what = fuzz._tree_mutate(tree, rng, [*fuzz.EXTREMES, "<!--<script>"])
            lines[k] = json.dumps(tree)
            return ("\n".join(lines) + "\n").encode(), f"json: {what}"
    return fuzz._bytes_mutate(data, rng)


def page_problem(folder: Path) -> str | None:
    """What is wrong with a page `report` wrote: raw '<' inside its JSON <script> block."""
    page = folder / "out" / "index.html"
    if not page.is_file() or page.is_symlink():
        return None
    html = page.read_text(errors="replace")
    start = html.find('id="nm-data">')
    if start < 0:
        return "no data block in the page"
    body = html[start + len('id="nm-data">') : html.find("</script>", start)]
    return "raw '<' in the page's JSON <script> block" if "<" in body else None


# ------------------------------------------------------------------------ signals


def draw_signal(rng: random.Random, command: str) -> dict:
    name = rng.choice(SIGNALS)
    if rng.random() < 0.7:
        return {"how": "hook", "point": rng.choice(HOOK_POINTS[command]), "name": name}
    return {"how": "timer", "delay": round(rng.uniform(0.0, 3.0), 3), "name": name}


class SignalPlan:
    """In the worker: the case's signal, armed for the run and disarmed after it."""

    def __init__(self, spec: dict | None):
        self.spec = spec
        self.timer = None

    def __enter__(self):
        from nmcompare.core.signals import TEST_HOOK

        self.hook = TEST_HOOK
        if self.spec and self.spec["how"] == "hook":
            os.environ[TEST_HOOK] = f"{self.spec['point']}:{self.spec['name']}"
        elif self.spec and self.spec["how"] == "timer":
            import threading

            signum = getattr(signal, self.spec["name"])
            self.timer = threading.Timer(self.spec["delay"], os.kill, (os.getpid(), signum))
            self.timer.daemon = True
            self.timer.start()
        return self

    def __exit__(self, *exc):
        os.environ.pop(self.hook, None)
        if self.timer is not None:
            self.timer.cancel()


def ignore_stray_signals() -> None:
    """The worker outlives its cases: a timer's signal that lands after `cli.main` put its
    handlers back must not end the worker."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, lambda *_: None)


def interrupted_code(code, spec) -> bool:
    return spec is not None and code == 128 + getattr(signal, spec["name"])


FUZZ = None
"""tools/fuzz.py, set by it when it loads this module (its tree and byte mutations)."""


def _fuzz():
    return FUZZ


def leftover(key: str) -> bool:
    """Whether a path (relative to the case folder) is what a killed run leaves in out/."""
    name = Path(key).name
    return key.startswith("out/") and (
        key == f"out/{LOCK_NAME}"
        or key.startswith("out/.nmcompare-staging-")
        or (name.startswith(".") and name.endswith(".tmp"))
    )


def cleanup(folder: Path) -> None:
    if folder.exists():
        release(folder)
        shutil.rmtree(folder, ignore_errors=True)
