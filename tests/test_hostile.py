"""Hostile folders, files, caches and signals: nothing written outside OUT, no abort, no
hang, one sentence for every refusal. One test per root cause, each reproducing the case
as it was found (the comment of each says what happened before the fix).

Signals are sent either at a fixed point through the `NMCOMPARE_TEST_SIGNAL_AT` hook
(`trace`: while Dr.Jit traces a mode's Python shader inside a Mitsuba pass) or, in a real
process, once its output lock has appeared: the outcome must not depend on when it lands.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import TEXTURES, scene_dict
from PIL import Image

from nmcompare import cli
from nmcompare.assets import library
from nmcompare.checks import bench, raster
from nmcompare.checks.reference_cache import CACHE_FORMAT, ReferenceCache
from nmcompare.core.errors import UserError
from nmcompare.data import ROOT as DATA
from nmcompare.io import exr, outputs
from nmcompare.io.outputs import LOCK_NAME, TEST_HOOK, OutputSet, output_lock
from nmcompare.present import page
from nmcompare.scene.config import load_config

MESHES = DATA / "meshes"
QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n"


def run_main(argv, capsys):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_error(err: str) -> str:
    """The one error sentence of a refused run (and nothing that looks like a traceback)."""
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("nmcompare: error:")]
    assert "Traceback" not in err and "usage:" not in err, err
    assert len(errors) == 1 and lines[-1] == errors[0], err
    return errors[0]


def tree(folder: Path) -> dict[str, bytes | str]:
    """Every entry below `folder` (links as their target text, hidden files included)."""
    out = {}
    for path in sorted(folder.rglob("*")):
        key = str(path.relative_to(folder))
        if path.is_symlink():
            out[key] = "link -> " + os.readlink(path)
        elif path.is_file():
            out[key] = path.read_bytes()
        else:
            out[key] = "folder"
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A 16x16 cube scene at 1 spp with a normal-map texture (so tbn has a Python shader)."""
    folder = tmp_path_factory.mktemp("tiny")
    shutil.copy(TEXTURES / "cube_normal.png", folder / "normal.png")
    scene = scene_dict(objects=[{"mesh": "cube", "normal_map": "normal.png"}], modes=["tbn"])
    scene["camera"].update(width=16, height=16)
    scene["render"]["spp"] = 1
    (folder / "scene.yaml").write_text(yaml.safe_dump(scene))
    return folder / "scene.yaml"


# --- 1. the output folder: nothing written through a link, leftovers cleaned, OSErrors ---


def test_a_lock_that_links_outside_is_never_written_through(tiny, tmp_path, capsys):
    """Before: `render` exited 0 and OUT/.nmcompare.lock -> ../outside/victim.txt made
    victim.txt hold the process id (O_RDWR | O_CREAT follows the link)."""
    (tmp_path / "outside").mkdir()
    victim = tmp_path / "outside" / "victim.txt"
    victim.write_text("the user's own file\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / LOCK_NAME).symlink_to("../outside/victim.txt")
    code, _, err = run_main(["render", tiny, "--out", out], capsys)
    assert code == 2
    assert "is a symbolic link where nmcompare keeps its lock file" in one_error(err)
    assert victim.read_text() == "the user's own file\n"
    assert tree(out) == {LOCK_NAME: "link -> ../outside/victim.txt"}


def test_outputs_replace_links_in_the_folder_and_never_follow_them(tmp_path):
    """The same rule for the outputs themselves: a target or a backup name that is a link
    is replaced (rename) or refused (O_EXCL | O_NOFOLLOW), the file it names untouched."""
    victim = tmp_path / "victim.txt"
    victim.write_text("keep\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "test.png").symlink_to(victim)
    (out / "test.exr").write_bytes(b"earlier exr")
    (out / f".test.exr.{os.getpid()}.bak").symlink_to(victim)  # where the backup goes
    with OutputSet(out) as outs:
        outs.stage("test.exr", lambda temp: Path(temp).write_bytes(b"new exr"))
        outs.stage("test.png", lambda temp: Path(temp).write_bytes(b"new png"))
        outs.commit()
    assert victim.read_text() == "keep\n"
    assert tree(out) == {"test.exr": b"new exr", "test.png": b"new png"}
    (tmp_path / "link").symlink_to(victim)
    with pytest.raises(FileExistsError):  # a link at a new file's name is never opened
        outputs.write_new(tmp_path / "link", b"x")
    assert victim.read_text() == "keep\n"


@pytest.mark.parametrize("kind", ["folder", "fifo"])
def test_a_lock_path_that_is_a_folder_or_a_fifo_is_one_sentence(tmp_path, kind):
    """Before: IsADirectoryError from os.open (a folder); a FIFO would block the open."""
    out = tmp_path / "out"
    out.mkdir()
    if kind == "folder":
        (out / LOCK_NAME).mkdir()
    else:
        os.mkfifo(out / LOCK_NAME)
    with pytest.raises(UserError, match="where nmcompare keeps its lock file") as caught:
        with output_lock(out):
            pass
    assert ("a folder" if kind == "folder" else "a FIFO") in str(caught.value)


@contextlib.contextmanager
def full_disk(folder: Path, monkeypatch):
    """`folder` on a file system with no space left: a real tmpfs filled up where mounting
    is allowed (root), else os.pwrite/os.write of the lock file failing with ENOSPC."""
    folder.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True
    ).returncode == 0  # fmt: skip
    try:
        if mounted:
            fd = os.open(folder / ".filler", os.O_WRONLY | os.O_CREAT)
            with contextlib.suppress(OSError):
                while os.write(fd, b"\0" * 4096):
                    pass
            os.close(fd)
        else:
            real_pwrite = os.pwrite

            def pwrite(fd, data, offset):
                if os.readlink(f"/proc/self/fd/{fd}").endswith(LOCK_NAME):
                    raise OSError(errno.ENOSPC, "No space left on device")
                return real_pwrite(fd, data, offset)

            monkeypatch.setattr(os, "pwrite", pwrite)
        yield
    finally:
        if mounted:
            subprocess.run(["umount", str(folder)], check=False)


@pytest.mark.parametrize("command", ["validate", "library", "report", "stress"])
def test_a_full_disk_at_the_lock_is_one_sentence(command, tiny, tmp_path, monkeypatch, capsys):
    """Before: OSError from os.write(pid) in validate, the library, report and stress."""
    out = tmp_path / "out"
    assets = tmp_path / "assets"
    assets.mkdir()
    (assets / "quad.obj").write_text(QUAD)
    argv = {
        "validate": ["validate", tiny, "--out", out],
        "library": ["validate", assets, "--out", out],
        "report": ["report", out],
        "stress": ["stress", "--quick", "--out", out],
    }[command]
    with full_disk(out, monkeypatch):
        code, _, err = run_main(argv, capsys)
        assert code == 2
        message = one_error(err)
        assert f"Cannot write the lock file '{out / LOCK_NAME}'" in message
        assert "no space left" in message and "--out" in message
        assert not (out / LOCK_NAME).exists()


@pytest.mark.parametrize(
    "point, command",
    [("lock", "render"), ("temporary", "render"), ("lock", "library"), ("staging", "library")],
)
def test_a_signal_just_after_a_hidden_file_is_made_leaves_none(
    point, command, tiny, tmp_path, monkeypatch, capsys
):
    """Before: a signal between making the lock file, a staged temporary or a library's
    staging folder and the `try` that removes it left that hidden file in OUT (found by the
    fuzzer: SIGTERM 19 ms into a run left `.nmcompare.lock` or `.t.<random>.exr.tmp`)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "earlier.txt").write_text("kept")
    assets = tmp_path / "assets"
    assets.mkdir()
    (assets / "quad.obj").write_text(QUAD)
    monkeypatch.setenv(TEST_HOOK, f"{point}:SIGTERM")
    argv = {"render": ["render", tiny], "library": ["validate", assets]}[command]
    code, _, err = run_main([*argv, "--out", out], capsys)
    assert code == 143, err[-3000:]
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == f"nmcompare: interrupted; {out} was left as it was."
    assert sorted(p.name for p in out.iterdir()) == ["earlier.txt"]


def quad_row(path: Path, out_dir: Path, options) -> dict:
    """A worker for the library's plumbing (nothing rendered): writes one file."""
    out_dir.mkdir()
    (out_dir / "seen.txt").write_text(path.name)
    row = library.error_row(path.name, "")
    return dict(row, verdict="agrees", error=None, primitives=1, islands=1)


def test_what_a_killed_library_run_left_is_cleaned_at_the_next_run(tmp_path):
    """Before: SIGKILL of a library run left .nmcompare-staging-* and the lock in OUT, and
    the next run did not clean them. Now the next run removes them and says so in one line."""
    assets = tmp_path / "assets"
    assets.mkdir()
    (assets / "quad.obj").write_text(QUAD)
    (assets / "other.obj").write_text(QUAD)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nmcompare", "validate", assets, "--out", out],
        env={**os.environ, "NMCOMPARE_TEST_HANG_ON": "quad.obj"},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not list(out.glob(".nmcompare-staging-*")):  # the workers have started
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    left = sorted(p.name for p in out.iterdir())
    assert LOCK_NAME in left and any(n.startswith(".nmcompare-staging-") for n in left)

    code = subprocess.run(
        [sys.executable, "-c", "import sys, test_hostile, nmcompare.assets.library as lib; "
         f"lib.validate_library([{str(assets)!r}], {str(out)!r}, None, jobs=1, "
         "worker='test_hostile:quad_row')"],
        capture_output=True, text=True, cwd=Path(__file__).parent,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )  # fmt: skip
    assert code.returncode == 0, code.stderr
    notes = [line for line in code.stderr.splitlines() if line.startswith("nmcompare: note:")]
    assert len(notes) == 1, code.stderr
    assert f"(process {proc.pid}, no longer running)" in notes[0]
    assert "the lock, 1 staging folder" in notes[0]
    assert sorted(p.name for p in out.iterdir()) == ["assets.jsonl", "other_obj", "quad_obj"]


def test_a_stale_lock_and_temporaries_are_removed_with_a_note(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / LOCK_NAME).write_text("4194303\n")  # above pid_max's default: no such process
    (out / ".test.abcd1234.exr.tmp").write_bytes(b"half an exr")  # as OutputSet names them
    (out / ".nmcompare-staging-4194303-x").mkdir()
    (out / "keep.txt").write_text("the user's")
    (out / ".notes.tmp").write_text("the user's own hidden file")
    code, _, err = run_main(["render", tiny, "--out", out], capsys)
    assert code == 0, err
    notes = [line for line in err.splitlines() if line.startswith("nmcompare: note: removed")]
    assert notes == [
        "nmcompare: note: removed what an earlier run (process 4194303, no longer running) "
        f"left in '{out}': the lock, 1 staging folder, 1 temporary file."
    ]
    assert sorted(p.name for p in out.iterdir()) == [
        ".notes.tmp",
        "keep.txt",
        "test.exr",
        "test.png",
    ]


# --- 2. every path read: link loops, FIFOs, devices and folders, before any blocking call ---


def loop(path: Path) -> Path:
    path.symlink_to(path.name)  # a link to itself
    return path


@pytest.mark.parametrize("key", ["albedo", "normal_map", "mesh"])
def test_a_link_loop_named_in_a_scene_is_one_sentence(key, tiny, tmp_path, capsys):
    """Before: RuntimeError ('Symlink loop from ...') from Path.resolve."""
    scene = yaml.safe_load(tiny.read_text())
    name = "loop.obj" if key == "mesh" else "loop.png"
    loop(tmp_path / name)
    scene["objects"][0][key] = name
    (tmp_path / "scene.yaml").write_text(yaml.safe_dump(scene))
    code, _, err = run_main(["render", tmp_path / "scene.yaml", "--out", tmp_path / "o"], capsys)
    assert code == 2
    assert f"objects[0].{key}: file '{name}' is a symbolic link loop" in one_error(err)
    assert not (tmp_path / "o").exists()


def test_link_loops_in_assets_and_libraries_are_one_sentence(tmp_path, capsys):
    """Before: RuntimeError from Path.resolve for an OBJ's mtllib, a glTF buffer, a .glb
    inside a library folder, and a loop named on the command line."""
    obj = tmp_path / "panel.obj"
    obj.write_text("mtllib loop.mtl\n" + (MESHES / "tangent_panel.obj").read_text())
    loop(tmp_path / "loop.mtl")
    code, _, err = run_main(["validate", obj, "--out", tmp_path / "o"], capsys)
    assert code == 2
    assert "mtllib 'loop.mtl' is refused: it is a symbolic link loop" in one_error(err)

    doc = json.loads((MESHES / "tangent_panel.gltf").read_text())
    doc["buffers"][0]["uri"] = "loop.bin"
    (tmp_path / "panel.gltf").write_text(json.dumps(doc))
    loop(tmp_path / "loop.bin")
    code, _, err = run_main(["validate", tmp_path / "panel.gltf", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "symbolic link loop" in one_error(err)

    lib = tmp_path / "lib"
    lib.mkdir()
    loop(lib / "x.glb")
    code, _, err = run_main(["validate", lib, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "No .gltf, .glb, .obj files in the folder" in one_error(err)
    code, _, err = run_main(["validate", lib / "x.glb", obj, "--out", tmp_path / "o"], capsys)
    assert code == 2 and f"'{lib / 'x.glb'}' is a symbolic link loop" in one_error(err)
    code, _, err = run_main(["validate", lib / "x.glb", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "the mesh file is a symbolic link loop" in one_error(err)
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def rendered(tiny, tmp_path_factory) -> Path:
    """A folder holding one render of the tiny scene (for the report's tests)."""
    out = tmp_path_factory.mktemp("rendered")
    assert cli.main(["render", str(tiny), "--out", str(out)]) == 0
    return out


def report_in_a_process(folder: Path) -> subprocess.CompletedProcess:
    """`report` in its own process, with a timeout: a hang is a failure, not a stuck suite."""
    return subprocess.run(
        [sys.executable, "-m", "nmcompare", "report", str(folder)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


@pytest.mark.parametrize(
    "name, make, words",
    [
        ("f.exr", os.mkfifo, "f.exr is a FIFO (named pipe), not an nmcompare output"),
        ("bench.json", os.mkfifo, "bench.json is a FIFO (named pipe), not an nmcompare output"),
        ("g.exr", os.mkdir, "g.exr is a directory, not an nmcompare output"),
        ("h.exr", loop, "h.exr is a symbolic link loop, not an nmcompare output"),
        ("stress.json", lambda p: p.symlink_to("/dev/zero"), "is a character device"),
    ],
)
def test_report_refuses_what_is_not_a_file_without_waiting(rendered, tmp_path, name, make, words):
    """Before: `report OUT` where OUT/f.exr is a FIFO hung in OpenEXR's open."""
    folder = tmp_path / "out"
    shutil.copytree(rendered, folder)
    make(folder / name)
    proc = report_in_a_process(folder)
    assert proc.returncode == 2 and words in one_error(proc.stderr)
    assert not (folder / "index.html").exists()


# --- 3. bench caches are data from strangers ---------------------------------------------

SHAPE = (16, 16, 3)
PARTS = {"scene": "abc", "size": [16, 16], "mode": "flat", "plan": "auto"}


def entry(cache: ReferenceCache, key="k", image=None, **meta):
    cache.check()
    record = {"format": CACHE_FORMAT, "parts": PARTS, "spp": 64, "rmse": 0.01,
              "predicted_rmse": 0.01, **meta}  # fmt: skip
    image = np.full(SHAPE, 0.5, np.float32) if image is None else image
    with open(cache.path(key), "wb") as f:
        np.savez(f, image=image, meta=np.array(json.dumps(record)))
    return cache.path(key)


def test_a_valid_entry_is_a_hit(tmp_path):
    cache = ReferenceCache(tmp_path)
    entry(cache)
    image, meta = cache.get("k", 16, PARTS, SHAPE)
    assert image.shape == SHAPE and image.dtype == np.float32 and meta["spp"] == 64
    assert cache.get("nothing", 16, PARTS, SHAPE) is None  # no entry: a plain miss
    assert "fewer than the 128 needed" in cache.get("k", 128, PARTS, SHAPE)


def truncated(path):
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])


def huge_header(path):
    """An image member whose .npy header claims a billion pixels: nothing may allocate."""
    head = b"{'descr': '<f4', 'fortran_order': False, 'shape': (100000, 10000, 3), }"
    head = head + b" " * (-(len(head) + 11) % 64) + b"\n"
    npy = b"\x93NUMPY\x01\x00" + len(head).to_bytes(2, "little") + head + b"\0" * 64
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("image.npy", npy)
        z.writestr("meta.npy", b"")


@pytest.mark.parametrize(
    "spoil, reason",
    [
        (lambda c: entry(c, image=np.zeros((3, 5, 3), np.float32), spp=10**9), "is (3, 5, 3)"),
        (lambda c: truncated(entry(c)), "not a readable .npz archive"),
        (lambda c: c.path("k").write_bytes(b"PK\x03\x04garbage"), "not a readable .npz"),
        (lambda c: huge_header(entry(c)), "is (100000, 10000, 3), not (16, 16, 3)"),
        (lambda c: entry(c, image=np.zeros(SHAPE, np.float64)), "is float64, not float32"),
        (lambda c: entry(c, image=np.full(SHAPE, np.nan, np.float32)), "NaN"),
        (lambda c: entry(c, spp=1e9), "spp 1000000000.0 is not a whole number"),
        (lambda c: entry(c, spp=-3), "spp -3"),
        (lambda c: entry(c, rmse="low"), "rmse low is not a number"),
        (lambda c: entry(c, format=1), "cache format 1"),
        (lambda c: entry(c, parts={**PARTS, "scene": "other"}), "records another scene"),
        (lambda c: os.mkfifo(c.path("k")), "it is a FIFO"),
        (lambda c: c.path("k").mkdir(), "it is a directory"),
        (lambda c: loop(c.path("k")), "it is a symbolic link loop"),
    ],
)
def test_a_bad_cache_entry_is_a_miss_that_says_why(tmp_path, spoil, reason):
    """Before: a wrong shape with a claimed 1e9 spp aborted the process (rc -6, lock left),
    a corrupt or truncated .npz raised BadZipFile, a FIFO would block np.load."""
    cache = ReferenceCache(tmp_path)
    cache.check()
    spoil(cache)
    found = cache.get("k", 16, PARTS, SHAPE)
    assert isinstance(found, str) and reason in found, found
    assert cache.refused == 1 and cache.hits == 0


@pytest.fixture(scope="module")
def bench_scene(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("bench")
    scene = scene_dict(modes=["flat"], objects=[{"mesh": "cube", "albedo": [0.5, 0.5, 0.5]}])
    scene["camera"].update(width=8, height=8)  # no normal map: no truth to render
    (folder / "scene.yaml").write_text(yaml.safe_dump(scene))
    return folder / "scene.yaml"


def bench_argv(scene, out, cache):
    return [sys.executable, "-m", "nmcompare", "bench", str(scene), "--quick", "--plans",
            "auto", "--out", str(out), "--cache", str(cache)]  # fmt: skip


def test_a_cache_entry_of_the_wrong_shape_is_rendered_again(bench_scene, tmp_path):
    """The case as found, in a real process (an abort would take pytest with it): the
    entry bench itself wrote, replaced by an image of the wrong shape claiming 1e9 spp."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    first = subprocess.run(bench_argv(bench_scene, out, cache), capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    (path,) = (cache / "references").glob("*.npz")
    config = load_config(bench_scene)  # the key the fuzzer places its entries at, too
    # --plans auto is measured against the mode's full reference: the one entry
    assert bench.reference_entry(config, "flat", bench.REF_PLAN, quick=True)[0] == path.stem
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
    meta["spp"] = 1e9
    with open(path, "wb") as f:
        np.savez(f, image=np.zeros((3, 5, 3), np.float32), meta=np.array(json.dumps(meta)))
    again = subprocess.run(bench_argv(bench_scene, out, cache), capture_output=True, text=True)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "is not used (its image.npy is (3, 5, 3), not (8, 8, 3)); rendering it" in again.stderr
    assert "terminate called" not in again.stderr and "Traceback" not in again.stderr
    assert not (out / LOCK_NAME).exists()
    with np.load(path) as data:  # replaced by a valid entry
        assert data["image"].shape == (8, 8, 3)


def test_truth_lights_on_a_small_image_is_skipped_with_a_reason():
    """Before: IndexError from truth_lights.compare when no face of the cube had 50 interior
    pixels (`bench --quick` of a 16x16 cube with a normal map)."""
    from nmcompare.checks import truth_lights
    from nmcompare.scene.config import parse_config
    from nmcompare.scene.prepare import prepare_objects

    scene = scene_dict()
    scene["camera"].update(width=16, height=16)
    config = parse_config(yaml.safe_dump(scene))
    found = truth_lights.compare(config, prepare_objects(config), quick=True)
    assert found == {"skipped": "no face of the cube covers 50 interior pixels at 16x16"}


def test_flip_of_a_black_reference_is_nan_not_an_exit():
    """The abort's root: FLIP's HDR mode calls exit() for a reference darker than its
    exposure range ("Start exposure must be smaller than stop exposure!"). In a process
    of its own, since an exit would end pytest."""
    code = (
        "import math, numpy as np, nmcompare.core.metrics as m\n"
        "black = np.zeros((8, 8, 3), np.float32)\n"
        "assert m.flip_parameters(black) is None\n"
        "assert math.isnan(m.flip_hdr(black + 0.5, black))\n"
        "assert math.isnan(m.flip_hdr(black, np.full_like(black, 1e-8)))\n"
        "assert 0 < m.flip_hdr(black + 0.5, np.full_like(black, 1e-5)) <= 1\n"
        "print('ok')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_an_empty_cache_flag_is_refused_and_a_full_cache_names_the_flag(
    bench_scene, tmp_path, monkeypatch, capsys
):
    """Before: --cache '' silently wrote ./references/; a full cache said 'choose another
    --out'."""
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(["bench", bench_scene, "--cache", "", "--out", "o"], capsys)
    assert code == 2 and "--cache is empty" in one_error(err)
    assert not (tmp_path / "references").exists() and not (tmp_path / "o").exists()

    cache = ReferenceCache(tmp_path / "c")
    cache.check()

    def full(file, **arrays):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", full)
    with pytest.raises(UserError) as caught:
        cache.put("k", np.zeros(SHAPE, np.float32), {"spp": 1, "rmse": 0, "predicted_rmse": 0})
    assert "choose another --cache" in str(caught.value) and "--out" not in str(caught.value)
    assert list((tmp_path / "c" / "references").iterdir()) == []


# --- 4. the page: header values type-checked, JSON in <script> escaped ----------------------


def test_a_corrupt_exr_is_one_sentence_with_what_openexr_said(rendered, tmp_path, capfd):
    """Before: OpenEXR's C library printed its own lines around the sentence (found by the
    fuzzer: a render EXR with a chunk offset zeroed)."""
    folder = tmp_path / "out"
    shutil.copytree(rendered, folder)
    data = bytearray((folder / "test.exr").read_bytes())
    data[-2000:] = bytes(2000)  # the last chunks' data and leaders
    (folder / "test.exr").write_bytes(bytes(data))
    assert cli.main(["report", str(folder)]) == 2
    err = capfd.readouterr().err
    assert "test.exr is not a readable nmcompare output" in one_error(err)
    assert not (folder / "index.html").exists()


def test_bad_header_values_are_left_out_with_a_note(rendered, tmp_path, capsys):
    """Before: `nmcompare.seconds.tbn = "fast"` was a ValueError, a `machine` header without
    `cores` a jinja2 UndefinedError (no page), and an EXR `nmcompare.modes` of
    `<!--<script>,...` reached the page's JSON with only `</` escaped."""
    folder = tmp_path / "out"
    shutil.copytree(rendered, folder)
    channels, meta = exr.read_layers(folder / "test.exr")
    meta["seconds.tbn"] = "fast"
    machine = json.loads(meta["machine"])
    del machine["cores"]
    meta["machine"] = json.dumps(machine)
    hostile = "<!--<script>"
    for c in "RGB":
        channels[f"{hostile}.{c}"] = channels[f"tbn.{c}"]
    meta["modes"] = f"{hostile},tbn"
    exr.save(folder / "test.exr", channels, meta)
    code, _, err = run_main(["report", folder], capsys)
    assert code == 0, err
    html = (folder / "index.html").read_text()
    notes = html[html.index('id="notes"') : html.index("</ul>", html.index('id="notes"'))]
    assert "test.exr: nmcompare.seconds.tbn is &#39;fast&#39;, not a number" in notes
    assert "test.exr: nmcompare.machine lacks cores" in notes
    assert "test.exr: nmcompare.modes entry &#39;&lt;!--&lt;script&gt;&#39; is not a mode" in notes
    assert 'id="render-test"' in html and "The outputs here record no machine." in html
    script = html[html.index('id="nm-data">') : html.index("</script>", html.index("nm-data"))]
    assert "<" not in script[len('id="nm-data">') :] and '"key":"tbn"' in script


def test_a_machine_record_without_its_optional_field_is_shown(rendered, tmp_path, capsys):
    """Before: a `machine` without `drjit_threads` (optional: older outputs lack it) was a
    jinja2 UndefinedError and no page (found by the fuzzer in a bench.json header)."""
    folder = tmp_path / "out"
    shutil.copytree(rendered, folder)
    channels, meta = exr.read_layers(folder / "test.exr")
    machine = json.loads(meta["machine"])
    assert "drjit_threads" in machine
    del machine["drjit_threads"]
    meta["machine"] = json.dumps(machine)
    exr.save(folder / "test.exr", channels, meta)
    code, _, err = run_main(["report", folder], capsys)
    assert code == 0, err
    html = (folder / "index.html").read_text()
    assert f"{machine['cores']} cores, Python {machine['python']}." in html
    assert "Dr.Jit threads" not in html


def test_a_layer_missing_a_channel_is_left_out_with_a_note(rendered, tmp_path, capsys):
    """Before: KeyError from exr.stack (found by the fuzzer: a render EXR without flat.B)."""
    folder = tmp_path / "out"
    shutil.copytree(rendered, folder)
    channels, meta = exr.read_layers(folder / "test.exr")
    for c in "RGB":
        channels[f"flat.{c}"] = channels[f"tbn.{c}"]
    del channels["flat.B"]
    meta["modes"] = "flat,tbn"
    exr.save(folder / "test.exr", channels, meta)
    code, _, err = run_main(["report", folder], capsys)
    assert code == 0, err
    html = (folder / "index.html").read_text()
    assert "test.exr: layer flat lacks one of its channels R, G, B" in html
    assert '"key":"tbn"' in html and '"key":"flat"' not in html


def test_json_outputs_missing_what_the_page_shows_are_one_sentence(tmp_path, capsys):
    """Before: a furnace.json whose settings lacked `width` was a jinja2 UndefinedError and
    no page (found by the fuzzer: one byte removed)."""
    furnace = {"rows": [], "quick": True, "ok": True, "problems": [], "t": 4.0, "seconds": 1.0,
               "settings": {"spp": 4, "seeds": 16}}  # fmt: skip
    (tmp_path / "furnace.json").write_text(json.dumps(furnace))
    code, _, err = run_main(["report", tmp_path], capsys)
    assert code == 2 and "furnace.json is not a readable nmcompare output (lacks 'width')" in (
        one_error(err)
    )
    furnace["settings"]["width"] = 32
    (tmp_path / "furnace.json").write_text(json.dumps(furnace))
    code, _, err = run_main(["report", tmp_path], capsys)
    assert code == 0, err


def test_script_json_escapes_every_angle_bracket_and_ampersand():
    text = page.script_json({"label": "</script><!--<script>&x"})
    assert "<" not in text and ">" not in text and "&" not in text
    assert json.loads(text) == {"label": "</script><!--<script>&x"}


# --- 5. signals: held back while Mitsuba runs a pass, in every command ---------------------


@pytest.mark.parametrize(
    "argv, signame",
    [
        (["render", "{scene}"], "SIGTERM"),
        (["validate", "{scene}"], "SIGINT"),
        (["stress", "--quick", "--modes", "tbn"], "SIGTERM"),
        (["furnace", "--quick", "--modes", "tbn"], "SIGINT"),
        (["bench", "{scene}", "--quick", "--plans", "auto", "--cache", "{cache}"], "SIGTERM"),
    ],
)
def test_a_signal_while_mitsuba_traces_a_shader_ends_the_run_cleanly(
    argv, signame, tiny, tmp_path, monkeypatch, capsys
):
    """Before: a signal whose handler ran inside Dr.Jit's tracing of a Python shader came out
    of mi.render as RuntimeError (drjit.custom(_RenderOp)), exit 1; `render` too, only never
    hit at that moment. The hook raises the signal there, every time a shader is traced."""
    out = tmp_path / "out"
    argv = [a.format(scene=tiny, cache=tmp_path / "cache") for a in argv]
    monkeypatch.setenv(TEST_HOOK, f"trace:{signame}")
    code, _, err = run_main([*argv, "--out", out], capsys)
    assert code == 128 + getattr(signal, signame), err[-3000:]
    assert "Traceback" not in err and "RuntimeError" not in err
    assert err.strip().splitlines()[-1] == f"nmcompare: interrupted; {out} was left as it was."
    assert not out.exists()


def test_a_signal_python_swallows_in_a_destructor_still_ends_the_run(
    tiny, tmp_path, monkeypatch, capsys
):
    """Before: a SIGTERM whose handler ran in a weakref callback of the garbage collector
    was printed as "Exception ignored in ..." and lost: `bench` exited 0 with its outputs
    written (found by the fuzzer, 1.06 s into a run). A `__del__` that raises the signal
    stands for that callback: the run ends at its commit, 143, OUT never made."""
    from nmcompare.rendering import renderer

    class Dropped:
        def __del__(self):  # Python cannot propagate what the handler raises here
            signal.raise_signal(signal.SIGTERM)

    real = renderer.render_passes

    def render_passes(*args, **kwargs):
        Dropped()
        return real(*args, **kwargs)

    monkeypatch.setattr(renderer, "render_passes", render_passes)
    out = tmp_path / "out"
    code, _, err = run_main(["render", tiny, "--out", out], capsys)
    assert code == 143, err[-3000:]
    assert "Exception ignored" not in err and "Traceback" not in err
    assert err.strip().splitlines()[-1] == f"nmcompare: interrupted; {out} was left as it was."
    assert not out.exists()


def test_a_signal_inside_a_held_import_waits_for_the_import(tmp_path, monkeypatch):
    """Before: a SIGTERM while matplotlib was first imported left it half-made in
    `sys.modules`, and the next run in the same process (the fuzzer's worker, an API user)
    failed with KeyError 'Rectangle:kwdoc'. A package whose first import raises the signal
    stands for it: the import completes, then the interrupt comes."""
    from nmcompare.cli.common import Interrupted, on_signal
    from nmcompare.core.signals import import_held

    package = tmp_path / "slow_package"
    package.mkdir()
    (package / "__init__.py").write_text(
        "import signal\nsignal.raise_signal(signal.SIGTERM)\nfrom . import rest\n"
    )
    (package / "rest.py").write_text("DONE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    previous = signal.signal(signal.SIGTERM, on_signal)
    try:
        with pytest.raises(Interrupted):
            import_held("slow_package")
        assert sys.modules["slow_package"].rest.DONE
    finally:
        signal.signal(signal.SIGTERM, previous)
        for name in ("slow_package", "slow_package.rest"):
            sys.modules.pop(name, None)


def test_a_signal_after_the_report_is_written_says_the_folder_was_updated(
    rendered, tmp_path, monkeypatch, capsys
):
    """Before: `report` said 'left as it was' after its page was committed (found by the
    fuzzer: SIGTERM at the `committed` point)."""
    folder = tmp_path / "out"
    shutil.copytree(rendered, folder)
    monkeypatch.setenv(TEST_HOOK, "committed:SIGTERM")
    code, _, err = run_main(["report", folder], capsys)
    assert code == 143
    assert err.strip().splitlines()[-1] == f"nmcompare: interrupted after {folder} was updated."
    assert (folder / "index.html").is_file()


def signal_after_lock(argv: list[str], out: Path, signum: int, delay: float):
    """Start `nmcompare argv --out out`, wait for its lock, wait `delay`, send `signum`."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "nmcompare", *map(str, argv), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    while not (out / LOCK_NAME).exists():
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    time.sleep(delay)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err


@pytest.mark.parametrize(
    "argv, signum, delay",
    [
        (["stress", "--quick"], signal.SIGTERM, 0.3),  # the whole run can take 1 s after the lock
        (["furnace", "--quick"], signal.SIGINT, 2.75),
    ],
)
def test_a_real_signal_during_a_run_gives_its_exit_status(argv, signum, delay, tmp_path):
    """The cases as found: SIGTERM during `stress`, SIGINT 2.75 s into `furnace` (after
    the lock appears) gave a RuntimeError or a fatal error at exit. A run that ends before
    the signal fails the test (exit 0), so the delays stay well inside each run."""
    out = tmp_path / "out"
    code, err = signal_after_lock(argv, out, signum, delay)
    assert code == 128 + signum, err[-3000:]
    assert "Traceback" not in err and "Fatal Python error" not in err
    assert err.strip().splitlines()[-1] == f"nmcompare: interrupted; {out} was left as it was."


def loaded(pid: int, library: str) -> bool:
    """Whether the process has mapped a shared library whose path contains `library`."""
    with contextlib.suppress(OSError):
        return library in Path(f"/proc/{pid}/maps").read_text()
    return False


@pytest.mark.parametrize("library", ["_multiarray_umath", "_pydantic_core"])
def test_a_signal_while_nmcompare_starts_gives_its_exit_status_and_sentence(tmp_path, library):
    """Before: SIGINT while the CLI imported its modules was a KeyboardInterrupt traceback,
    or pydantic's SchemaError when it landed while the scene schema was built (found by the
    fuzzer's timed signals). Sent as soon as numpy (loaded while the parser is built) or
    pydantic's core (the schema) is in the process's memory map."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nmcompare", "render", "cube", "--spp", "1", "--out", out],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not loaded(proc.pid, library):
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.002)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "Error" not in err, err[-2000:]
    assert err.strip().splitlines()[-1].startswith("nmcompare: interrupted"), err
    assert not out.exists()


def test_a_signal_while_a_16_bit_png_loads_dr_jit_gives_its_exit_status(tmp_path):
    """Before: SIGHUP while the 16-bit PNG reader imported Mitsuba (before any render: Dr.Jit
    initialising its extension) left `drjit` half-imported, a NameError traceback (found
    by the fuzzer, 124 ms into a render). Sent as soon as Dr.Jit's extension is mapped."""
    import png

    rows = np.full((4, 4 * 3), 40000, np.uint16)
    with open(tmp_path / "albedo16.png", "wb") as f:
        png.Writer(4, 4, bitdepth=16, greyscale=False).write(f, rows.tolist())
    scene = tmp_path / "s.yaml"
    scene.write_text(
        "camera: {width: 8, height: 8}\nrender: {spp: 1}\n"
        "objects: [{mesh: cube, albedo: albedo16.png}]\n"
    )
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nmcompare", "render", scene, "--out", out],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not loaded(proc.pid, "_drjit_ext"):
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.001)
    proc.send_signal(signal.SIGHUP)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 129, err[-2000:]
    assert "Traceback" not in err and "Error" not in err, err[-2000:]
    assert err.strip().splitlines()[-1] == f"nmcompare: interrupted; {out} was left as it was."
    assert not out.exists()


# --- 6. the command line: one sentence per mistake, numbers bounded, no numpy warnings -----


@pytest.mark.parametrize(
    "argv, words",
    [
        (["render", "cube", "--spp", "1.5"], "--spp '1.5' is not a whole number"),
        (["render", "cube", "--spp", str(2**31)], "--spp 2147483648 is out of range"),
        (["bench", "cube", "--seeds", "4.5"], "--seeds '4.5' is not a whole number"),
        (["bench", "cube", "--seeds", "1000000000000"], "--seeds 1000000000000 is out of range"),
        (["bench", "cube", "--seeds", "2"], "--seeds 2 is too few"),
        (["validate", "a", "b", "--jobs", "two"], "--jobs 'two' is not a whole number"),
        (["validate", "a", "b", "--jobs", "100000"], "--jobs 100000 is out of range"),
        (["validate", "a.glb", "--views", "1e3"], "--views '1e3' is not a whole number"),
        (["validate", "x.yaml", "--tolerance", "abc"], "--tolerance 'abc' is not a number"),
        (["render", "cube", "--bogus"], "unrecognized arguments: --bogus"),
        (["nope"], "invalid choice: 'nope'"),
    ],
)
def test_a_bad_command_line_is_one_sentence(argv, words, tmp_path, monkeypatch, capsys):
    """Before: argparse's usage block, and --seeds 1000000000000 was accepted."""
    monkeypatch.chdir(tmp_path)
    code, out, err = run_main(argv, capsys)
    assert code == 2 and out == "" and words in one_error(err)
    assert list(tmp_path.iterdir()) == []


def test_numpy_warnings_stay_off_the_terminal(capfd):
    with cli.quiet_numerics():
        np.array([1.0, 0.0], np.float32) / np.float32(0.0)
        np.float32(3e38) * np.float32(10)
    assert capfd.readouterr().err == ""


# --- 7. textures of any shape give the verdict their texels imply --------------------------


def texture_scene(folder: Path, texels: np.ndarray, name: str) -> Path:
    Image.fromarray(texels).save(folder / f"{name}.png")
    scene = scene_dict(objects=[{"mesh": "cube", "normal_map": f"{name}.png"}], name=name)
    scene["camera"].update(width=40, height=40)
    scene["render"]["spp"] = 1
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(scene))
    return path


def p99s(path: Path, capsys) -> dict[str, float]:
    code, out, err = run_main(["validate", path, "--out", path.parent / "out", "--json"], capsys)
    assert code in (0, 1), err
    report = json.loads(out)
    return {mode: r["overall"]["p99"] for mode, r in report["modes"].items()}


@pytest.mark.parametrize("width, height", [(65536, 1), (1, 65536), (1, 1)])
def test_a_uniform_map_of_any_shape_agrees(width, height, tmp_path, capsys):
    """Before: a uniform 1x65536 map was accepted and disagreed at p99 125.6 degrees (the
    raster's GL texture, over GL_MAX_TEXTURE_SIZE, read as zeros); its 1x1 twin agreed."""
    texels = np.empty((height, width, 3), np.uint8)
    texels[...] = (150, 110, 230)
    assert all(p < 0.01 for p in p99s(texture_scene(tmp_path, texels, "u"), capsys).values())


def tilted(width: int, height: int) -> np.ndarray:
    """A map whose tilt varies along both axes (texel-to-texel changes under a degree)."""
    x = (np.arange(width) + 0.5) / width
    y = (np.arange(height) + 0.5) / height
    ax = 0.3 * np.sin(2 * np.pi * (3 * x[None, :] + 2 * y[:, None]))
    ay = 0.3 * np.cos(2 * np.pi * (2 * x[None, :] - 3 * y[:, None]))
    n = np.stack([ax, ay, np.ones_like(ax)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return np.round((n * 0.5 + 0.5) * 255).astype(np.uint8)


@pytest.mark.parametrize("width, height", [(20000, 1), (1, 20000), (3, 5), (1000, 37), (17, 16385)])
def test_maps_of_extreme_and_odd_shapes_agree(width, height, tmp_path, capsys):
    found = p99s(texture_scene(tmp_path, tilted(width, height), "t"), capsys)
    assert set(found) == {"mitsuba", "tbn"} and all(p < 0.05 for p in found.values()), found


def test_a_folded_texture_is_looked_up_exactly_as_an_unfolded_one(monkeypatch):
    """Fold a 150x40 map into rows of 128 texels (a limit its width exceeds): every render
    target equals the unfolded raster's, bit for bit, with both filters."""
    from nmcompare.checks.validate import raster_inputs
    from nmcompare.scene.config import parse_config
    from nmcompare.scene.prepare import prepare_objects

    scene = scene_dict()
    scene["camera"].update(width=32, height=32)
    config = parse_config(yaml.safe_dump(scene))
    camera, objs, lights = raster_inputs(config, prepare_objects(config))
    texels = tilted(150, 40).astype(np.float32) / 255
    for filter_name in ("bilinear", "nearest"):
        objs = [dataclasses.replace(o, normal_map=texels, filter=filter_name) for o in objs]
        plain = raster.rasterize(camera, objs, lights)
        monkeypatch.setattr(raster, "max_texture_size", lambda ctx: 128)
        folded = raster.rasterize(camera, objs, lights)
        monkeypatch.undo()
        for name in ("normal", "albedo", "direct"):
            assert np.array_equal(getattr(plain, name), getattr(folded, name)), name
        assert plain.mask.sum() > 200
        assert np.ptp(plain.normal[plain.mask], axis=0).max() > 0.1  # the map varies
