"""Outputs as a set: a failure or a signal leaves the earlier set or the whole new one.

Signals are sent at fixed points of the write through the `NMCOMPARE_TEST_SIGNAL_AT` hook
(`nmcompare.io.outputs.signal_hook`), never by timing.
"""

from __future__ import annotations

import errno
import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import TEXTURES, scene_dict

from nmcompare import cli
from nmcompare.core.errors import UserError
from nmcompare.io.outputs import LOCK_NAME, TEST_HOOK, OutputSet, atomic_write, output_lock

EARLIER = {"test.exr": b"earlier exr bytes", "test.png": b"earlier png bytes"}


def digests(folder) -> dict[str, str]:
    """sha256 of every entry in `folder`, hidden ones (temporaries, backups) included."""
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "folder"
        for p in folder.iterdir()
    }


def earlier_set(folder) -> dict[str, str]:
    folder.mkdir(exist_ok=True)
    for name, data in EARLIER.items():
        (folder / name).write_bytes(data)
    return digests(folder)


def write(data: bytes):
    return lambda temp: open(temp, "wb").write(data)


def test_failed_write_keeps_the_earlier_file(tmp_path):
    target = tmp_path / "result.exr"
    target.write_bytes(b"earlier")

    def broken(temp):
        with open(temp, "wb") as f:
            f.write(b"half a file")
        raise RuntimeError("a bug in a writer")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken)
    assert target.read_bytes() == b"earlier"
    assert [p.name for p in tmp_path.iterdir()] == ["result.exr"]


def test_successful_write_replaces_and_is_readable(tmp_path):
    target = tmp_path / "result.png"
    target.write_bytes(b"earlier")
    atomic_write(target, write(b"new"))
    assert target.read_bytes() == b"new"
    assert oct(target.stat().st_mode & 0o777) == "0o644"


def test_a_set_is_committed_whole(tmp_path):
    out = tmp_path / "out"
    earlier_set(out)
    with OutputSet(out) as outs:
        outs.stage("test.exr", write(b"new exr"))
        outs.stage("test.png", write(b"new png"))
        outs.stage("extra.png", write(b"a file that did not exist"))
        assert (out / "test.exr").read_bytes() == EARLIER["test.exr"]  # nothing before commit
        outs.commit()
    assert outs.committed
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {
        "test.exr": b"new exr",
        "test.png": b"new png",
        "extra.png": b"a file that did not exist",
    }


def test_a_failed_second_rename_is_rolled_back(tmp_path, monkeypatch):
    """The first rename succeeded, the second fails: the first is undone."""
    out = tmp_path / "out"
    before = earlier_set(out)
    real_replace, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise PermissionError(errno.EPERM, "Operation not permitted", src, None, dst)
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(UserError, match=r"test.png.*left as it was"), OutputSet(out) as outs:
        outs.stage("test.exr", write(b"new exr"))
        outs.stage("test.png", write(b"new png"))
        outs.commit()
    assert len(calls) == 3  # exr, png (failed), then exr's backup put back
    assert digests(out) == before and not outs.committed


def test_an_immutable_target_leaves_the_set_as_it_was(tmp_path):
    out = tmp_path / "out"
    before = earlier_set(out)
    png = out / "test.png"
    if subprocess.run(["chattr", "+i", png], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here")
    try:
        with pytest.raises(UserError, match="left as it was"), OutputSet(out) as outs:
            outs.stage("test.exr", write(b"new exr"))
            outs.stage("test.png", write(b"new png"))
            outs.commit()
    finally:
        subprocess.run(["chattr", "-i", png], check=True)
    assert digests(out) == before


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT])
def test_a_full_disk_is_one_sentence_and_leaves_nothing(tmp_path, code):
    out = tmp_path / "out"
    before = earlier_set(out)

    def full(temp):
        open(temp, "wb").write(b"half")
        raise OSError(code, os.strerror(code))

    with pytest.raises(UserError, match="No space left") as err, OutputSet(out) as outs:
        outs.stage("test.exr", write(b"new exr"))
        outs.stage("test.png", full)
        outs.commit()
    assert "test.png" in str(err.value) and "\n" not in str(err.value)
    assert digests(out) == before


def test_a_second_run_is_refused_by_the_lock(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with output_lock(out):
        assert (out / LOCK_NAME).read_text() == f"{os.getpid()}\n"
        with pytest.raises(UserError, match=f"process {os.getpid()}"), output_lock(out):
            pass
    assert not (out / LOCK_NAME).exists()  # removed when the run ends
    with output_lock(out):  # and free again
        pass


# --- the CLI, in process (fast: Mitsuba's kernels are compiled once) ---------------------


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    """32x32 at 1 spp, two modes, with a normal-map texture."""
    scene = scene_dict(
        objects=[{"mesh": "cube", "normal_map": str(TEXTURES / "cube_normal.png")}],
        modes=["flat", "tbn"],
    )
    scene["camera"].update(width=32, height=32)
    scene["render"]["spp"] = 1
    path = tmp_path_factory.mktemp("scene") / "scene.yaml"
    path.write_text(yaml.safe_dump(scene))
    return path


def run_main(argv, capsys):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


POINTS = {  # where the signal is sent, and whether the new set is then in place
    "stage:test.exr": False,  # while staging: the EXR is staged, the PNG is not
    "staged": False,  # all staged, no rename yet
    "renamed:1": True,  # between the first and the second rename: deferred
    "committed": True,  # after the commit
}


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM", "SIGHUP"])
@pytest.mark.parametrize("point", list(POINTS))
def test_a_signal_leaves_the_old_set_or_the_new_one(
    tiny_scene, tmp_path, monkeypatch, capsys, point, signame
):
    out = tmp_path / "out"
    before = earlier_set(out)
    monkeypatch.setenv(TEST_HOOK, f"{point}:{signame}")
    previous = signal.getsignal(signal.SIGTERM)
    code, _, err = run_main(["render", tiny_scene, "--out", out], capsys)
    assert signal.getsignal(signal.SIGTERM) is previous  # main() puts the handlers back
    assert code == 128 + getattr(signal, signame)
    assert "Traceback" not in err
    message = err.strip().splitlines()[-1]
    if POINTS[point]:
        assert message == f"nmcompare: interrupted after {out} was updated."
        assert sorted(digests(out)) == ["test.exr", "test.png"]  # no temporary, no backup
        for name, data in EARLIER.items():
            assert (out / name).read_bytes() != data
        assert (out / "test.exr").read_bytes()[:4] == b"\x76\x2f\x31\x01"  # EXR magic
        assert (out / "test.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    else:
        assert message == f"nmcompare: interrupted; {out} was left as it was."
        assert digests(out) == before


def test_a_folder_in_the_way_is_refused_before_rendering(tiny_scene, tmp_path, capsys):
    out = tmp_path / "out"
    earlier_set(out)
    (out / "test.png").unlink()
    (out / "test.png").mkdir()
    before = digests(out)
    code, _, err = run_main(["render", tiny_scene, "--out", out], capsys)
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "test.png' is a folder" in err and "test:" not in err  # nothing rendered
    assert digests(out) == before


def test_a_full_disk_through_the_cli(tiny_scene, tmp_path, monkeypatch, capsys):
    """The disk fills while the PNG's bytes are written (after the EXR was staged)."""
    real_write_bytes = Path.write_bytes

    def full_disk(self, data):
        if not self.name.endswith(".png.tmp"):
            return real_write_bytes(self, data)
        real_write_bytes(self, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full_disk)
    out = tmp_path / "out"
    before = earlier_set(out)
    code, _, err = run_main(["render", tiny_scene, "--out", out], capsys)
    assert code == 2 and "Traceback" not in err
    message = err.strip().splitlines()[-1]
    assert message.startswith("nmcompare: error: No space left in") and "test.png" in message
    assert digests(out) == before


def test_without_flock_the_run_goes_on_unlocked_and_leaves_no_lock_file(tmp_path, monkeypatch):
    """A file system without flock (some network mounts): the run is not refused, and the
    lock file it made is removed at once (it stayed behind, looking like a dead run's)."""
    import fcntl

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    out = tmp_path / "out"
    out.mkdir()
    with output_lock(out):
        (out / "result.txt").write_text("written unlocked")
        assert not (out / LOCK_NAME).exists()
    assert sorted(p.name for p in out.iterdir()) == ["result.txt"]


def test_a_concurrent_run_is_refused(tiny_scene, tmp_path, capsys):
    out = tmp_path / "out"
    before = earlier_set(out)
    with output_lock(out):
        code, _, err = run_main(["render", tiny_scene, "--out", out], capsys)
        assert code == 2 and "Traceback" not in err
        assert f"Another nmcompare run (process {os.getpid()}) is writing into" in err
        assert "done" not in err  # refused before rendering
    assert digests(out) == before


def test_sigterm_in_a_real_process(tiny_scene, tmp_path):
    """The same in a child process: its exit status is 143 and nothing is left behind."""
    out = tmp_path / "out"
    before = earlier_set(out)
    proc = subprocess.run(
        [sys.executable, "-m", "nmcompare", "render", tiny_scene, "--out", out],
        capture_output=True, text=True, env={**os.environ, TEST_HOOK: "stage:test.exr:SIGTERM"},
    )  # fmt: skip
    assert proc.returncode == 143, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        f"nmcompare: interrupted; {out} was left as it was."
    )
    assert "Traceback" not in proc.stderr
    assert digests(out) == before


def test_an_interrupted_run_removes_the_folders_it_created(
    tiny_scene, tmp_path, monkeypatch, capsys
):
    """ "Left as it was" holds for the folder too: a run that created OUT (and a parent)
    and was interrupted before its commit removes them again; one that committed keeps them."""
    out = tmp_path / "new" / "out"
    monkeypatch.setenv(TEST_HOOK, "staged:SIGINT")
    code, _, err = run_main(["render", tiny_scene, "--out", out], capsys)
    assert code == 130 and err.strip().endswith("was left as it was.")
    assert not (tmp_path / "new").exists()
    monkeypatch.setenv(TEST_HOOK, "committed:SIGINT")
    code, _, err = run_main(["render", tiny_scene, "--out", out], capsys)
    assert code == 130 and sorted(p.name for p in out.iterdir()) == ["test.exr", "test.png"]
