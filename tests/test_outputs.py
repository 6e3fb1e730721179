"""Atomic writes: a failed or interrupted write leaves the earlier file and no debris."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import yaml
from conftest import TEXTURES, scene_dict

from nmcompare.outputs import atomic_write


def test_failed_write_keeps_the_earlier_file(tmp_path):
    target = tmp_path / "result.exr"
    target.write_bytes(b"earlier")

    def broken(temp):
        with open(temp, "wb") as f:
            f.write(b"half a file")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken)
    assert target.read_bytes() == b"earlier"
    assert [p.name for p in tmp_path.iterdir()] == ["result.exr"]


def test_successful_write_replaces_and_is_readable(tmp_path):
    target = tmp_path / "result.png"
    target.write_bytes(b"earlier")
    atomic_write(target, lambda temp: open(temp, "wb").write(b"new"))
    assert target.read_bytes() == b"new"
    assert oct(target.stat().st_mode & 0o777) == "0o644"


def test_interrupted_render_leaves_earlier_outputs(tmp_path):
    """Ctrl-C in the middle of rendering: exit 130, earlier outputs byte for byte intact."""
    scene = scene_dict(objects=[{"mesh": "cube", "normal_map": str(TEXTURES / "cube_normal.png")}])
    scene["camera"].update(width=512, height=512)
    scene["render"]["spp"] = 256
    config = tmp_path / "scene.yaml"
    config.write_text(yaml.safe_dump(scene))
    out = tmp_path / "out"
    out.mkdir()
    for name in ("test.exr", "test.png"):
        (out / name).write_bytes(b"earlier " + name.encode())
    proc = subprocess.Popen(
        [sys.executable, "-m", "nmcompare.cli", "render", str(config), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    first_line = proc.stderr.readline()  # "test: <config>", printed just before rendering
    assert "scene.yaml" in first_line
    time.sleep(0.5)  # inside the first mode's render (each takes seconds at 256 spp)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    for name in ("test.exr", "test.png"):
        assert (out / name).read_bytes() == b"earlier " + name.encode()
    assert sorted(p.name for p in out.iterdir()) == ["test.exr", "test.png"]
