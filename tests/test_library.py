"""The library: discovery, one process per asset, its timeout, memory cap and crash rows,
the local and Dask backends giving the same rows, and the command's exit status."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from asset_files import write_box

from nmcompare.assets import library
from nmcompare.checks.validate import uv_islands
from nmcompare.core.errors import UserError
from nmcompare.data import ROOT as DATA
from nmcompare.io.mesh_files import load_mesh_file

REPO = Path(__file__).resolve().parents[1]
MESHES = DATA / "meshes"
MESH_WORKER = "test_library:mesh_row"


def mesh_row(path: Path, out_dir: Path, options) -> dict:
    """A real worker for the plumbing tests: read the mesh, count its UV islands, write a
    file, and call an asset with a mirrored island 'disagrees' (nothing is rendered)."""
    mesh = load_mesh_file(path, str(path.name)).mesh
    island, orientation = uv_islands(mesh.positions, mesh.normals, mesh.uvs, mesh.faces)
    out_dir.mkdir()
    (out_dir / "islands.json").write_text(json.dumps(island.tolist()))
    mirrored = bool((orientation < 0).any())
    return {
        "asset": str(path),
        "primitives": 1,
        "islands": len(orientation),
        "verdict": "disagrees" if mirrored else "agrees",
        "worst": None,
        "coverage": {"triangles": 1.0, "islands_seen": len(orientation), "islands_unchecked": 0},
        "not_checked": [],
        "seconds": 0.0,
        "error": None,
    }


QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n"
"""One UV island, not mirrored: the plumbing worker calls it 'agrees'."""


@pytest.fixture
def folder(tmp_path) -> Path:
    """Five assets (two in a subfolder, one corrupt), a scene file and a link leading out."""
    root = tmp_path / "assets"
    (root / "sub").mkdir(parents=True)
    shutil.copy(MESHES / "tangent_panel.glb", root / "panel.glb")
    (root / "quad.obj").write_text(QUAD)
    shutil.copy(MESHES / "mirrored_panel.obj", root / "sub" / "mirrored.obj")
    shutil.copy(MESHES / "tangent_panel.gltf", root / "sub" / "panel.gltf")
    (root / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    (root / "notes.yaml").write_text("name: x\n")
    outside = tmp_path / "outside.obj"
    shutil.copy(MESHES / "tangent_panel.obj", outside)
    (root / "link_out.obj").symlink_to(outside)
    (root / "linked_dir").symlink_to(tmp_path, target_is_directory=True)
    return root


def rows_without_seconds(rows):
    return [{k: v for k, v in row.items() if k != "seconds"} for row in rows]


def test_discovery_walks_sorted_and_stays_in_the_folder(folder):
    names = [a.name for a in library.discover([folder])]
    assert names == ["broken.glb", "panel.glb", "quad.obj", "sub/mirrored.obj", "sub/panel.gltf"]
    ids = [a.id for a in library.discover([folder])]
    assert ids == ["broken_glb", "panel_glb", "quad_obj", "sub__mirrored_obj", "sub__panel_gltf"]
    glob = library.discover([str(folder / "**" / "*.gl*")])
    assert [a.path.name for a in glob] == ["broken.glb", "panel.glb", "panel.gltf"]
    # named below the glob's own folder, like a folder's files, wherever the shell stands
    assert [a.name for a in glob] == ["broken.glb", "panel.glb", "sub/panel.gltf"]
    # The same file twice is one asset; a scene file or a missing path is refused.
    assert len(library.discover([folder / "panel.glb", folder / "panel.glb"])) == 1
    for bad in ([folder / "notes.yaml"], [folder / "missing.glb"], [folder / "*.fbx"]):
        with pytest.raises(UserError):
            library.discover(bad)


def test_a_link_inside_the_folder_counts(folder):
    (folder / "again.glb").symlink_to(folder / "panel.glb")
    assert "again.glb" in [a.name for a in library.discover([folder])]


def test_a_glob_over_two_folders_keeps_their_names_apart(tmp_path):
    for name in ("v1", "v2"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "x.obj").write_text(QUAD)
    assets = library.discover([str(tmp_path / "**" / "x.obj")])
    assert [a.name for a in assets] == ["v1/x.obj", "v2/x.obj"]


def test_two_folders_may_hold_the_same_name(tmp_path):
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "x.obj").write_text(QUAD)
    assets = library.discover([tmp_path / "b", tmp_path / "a"])
    assert [(a.name, a.id) for a in assets] == [("a/x.obj", "a__x_obj"), ("b/x.obj", "b__x_obj")]


def test_colliding_output_folders_are_refused(tmp_path):
    (tmp_path / "a__b.obj").write_text("")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "b.obj").write_text("")
    with pytest.raises(UserError, match="share the output folder"):
        library.discover([tmp_path])


def test_wants_library(folder):
    assert library.wants_library([folder])
    assert library.wants_library([folder / "panel.glb", folder / "broken.glb"])
    assert library.wants_library([Path(f"{folder}/*.glb")])
    assert not library.wants_library([folder / "panel.glb"])


def test_each_asset_is_a_row_and_a_broken_one_is_one_sentence(folder, tmp_path):
    out = tmp_path / "out"
    rows = library.validate_library([folder], out, None, jobs=2, worker=MESH_WORKER)
    verdicts = {r["asset"]: r["verdict"] for r in rows}
    assert list(verdicts.items()) == [
        ("broken.glb", "error"),
        ("panel.glb", "disagrees"),  # its panel has a mirrored half
        ("quad.obj", "agrees"),
        ("sub/mirrored.obj", "disagrees"),
        ("sub/panel.gltf", "disagrees"),
    ]
    broken = rows[0]["error"]
    assert "broken.glb" in broken and "\n" not in broken and "Traceback" not in broken
    assert library.exit_code(rows) == 1
    # The worker wrote into each asset's own folder; the JSON Lines file is the rows.
    assert json.loads((out / "sub__mirrored_obj" / "islands.json").read_text())
    lines = (out / "assets.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == rows
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries, no lock


@pytest.mark.parametrize(
    ("hook", "timeout_s", "message"),
    [
        ("NMCOMPARE_TEST_CRASH_ON", 60, "killed by SIGSEGV"),
        ("NMCOMPARE_TEST_HANG_ON", 15, "timed out after 15 s"),  # slack for a loaded machine
        ("NMCOMPARE_TEST_MEMORY_ON", 60, "used more than 0.5 GiB"),
    ],
)
def test_a_crash_a_hang_or_a_memory_blowup_is_one_error_row(
    folder, tmp_path, monkeypatch, hook, timeout_s, message
):
    monkeypatch.setenv(hook, "sub/mirrored.obj")  # two paths given: the folder's name first
    rows = library.validate_library(
        [folder / "quad.obj", folder / "sub"],
        tmp_path / "out",
        None,
        jobs=2,
        timeout_s=timeout_s,
        memory_gib=0.5,
        worker=MESH_WORKER,
    )
    verdicts = {r["asset"]: r["verdict"] for r in rows}
    assert verdicts == {
        "quad.obj": "agrees", "sub/mirrored.obj": "error", "sub/panel.gltf": "disagrees"
    }  # fmt: skip
    (bad,) = [r for r in rows if r["verdict"] == "error"]
    assert message in bad["error"], bad["error"]


def test_a_crash_on_a_dask_worker_is_one_error_row(folder, tmp_path, monkeypatch):
    import distributed  # in the dev extra, so CI runs this test

    monkeypatch.setenv("NMCOMPARE_TEST_CRASH_ON", "quad.obj")
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        rows = library.validate_library(
            [folder / "quad.obj", folder / "sub"], tmp_path, None, backend=client,
            worker=MESH_WORKER,
        )  # fmt: skip
    verdicts = {r["asset"]: r["verdict"] for r in rows}
    assert verdicts == {
        "quad.obj": "error", "sub/mirrored.obj": "disagrees", "sub/panel.gltf": "disagrees"
    }  # fmt: skip
    assert "SIGSEGV" in rows[0]["error"]


def test_bad_limits_are_user_errors(folder, tmp_path):
    for kwargs in ({"jobs": 0}, {"timeout_s": 0}, {"memory_gib": -1.0}):
        with pytest.raises(UserError):
            library.validate_library([folder], tmp_path / "out", None, **kwargs)
    assert not (tmp_path / "out").exists()


# --- the real validate_asset, through the command line ------------------------------------

ASSET_FLAGS = ("--views", "2", "--size", "32")  # two opposite diagonals see all six faces


def nmcompare(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "nmcompare", "validate", *map(str, args)],
        capture_output=True, text=True, env={**os.environ, **(env or {})},
    )  # fmt: skip


@pytest.fixture(scope="module")
def boxes(tmp_path_factory) -> Path:
    """A correct box, a box whose faces 0, 2 and 4 have mirrored UVs, and a corrupt file."""
    root = tmp_path_factory.mktemp("library") / "boxes"
    (root / "sub").mkdir(parents=True)
    write_box(root / "plain.glb")
    write_box(root / "sub" / "mirrored.gltf", mirrored=(0, 2, 4))
    (root / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    return root


@pytest.fixture(scope="module")
def two_jobs(boxes, tmp_path_factory):
    out = tmp_path_factory.mktemp("two_jobs")
    proc = nmcompare(boxes, "--out", out, "--jobs", "2", *ASSET_FLAGS)
    return proc, out, read_rows(out)


def read_rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "assets.jsonl").read_text().splitlines()]


def test_a_folder_gives_each_asset_its_verdict_and_folder(two_jobs):
    proc, out, rows = two_jobs
    assert proc.returncode == 1, proc.stderr  # broken.glb could not be validated
    assert "Traceback" not in proc.stderr
    broken, plain, mirrored = rows
    assert [r["asset"] for r in rows] == ["broken.glb", "plain.glb", "sub/mirrored.gltf"]
    for row in (plain, mirrored):  # mirrored UVs with the right tangents: a correct file
        assert row["verdict"] == "right" and row["islands"] == 6 and row["failed"] == []
        assert row["coverage"]["triangles_checked"] == 1.0
    assert plain["renderers"]["mitsuba"]["islands_visibly_off"] == 0
    assert mirrored["renderers"]["mitsuba"]["islands_visibly_off"] == 3  # faces 0, 2 and 4
    assert broken["verdict"] == "error" and broken["primitives"] is None
    assert "broken.glb" in broken["error"] and "\n" not in broken["error"]
    assert "internal error" not in broken["error"]
    (line,) = [line for line in proc.stdout.splitlines() if "sub/mirrored.gltf" in line]
    assert "right" in line
    assert (out / "plain_glb" / "plain.glb.asset.json").is_file()
    assert (out / "sub__mirrored_gltf" / "mirrored.gltf.asset.json").is_file()
    assert "broken.glb" in proc.stderr and "sub/mirrored.gltf" not in proc.stderr


def test_a_named_renderer_makes_a_library_row_wrong(boxes, tmp_path):
    """`--renderer mitsuba`: the box with mirrored faces is wrong for a team shipping on
    Mitsuba (its frame has no handedness), the plain box is right."""
    proc = nmcompare(boxes / "plain.glb", boxes / "sub", "--out", tmp_path, "--renderer",
                     "mitsuba", *ASSET_FLAGS)  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    plain, mirrored = read_rows(tmp_path)
    assert plain["verdict"] == "right" and plain["renderers_off"] == []
    assert mirrored["verdict"] == "wrong" and mirrored["renderers_off"] == ["mitsuba"]
    (line,) = [line for line in proc.stdout.splitlines() if "sub/mirrored.gltf" in line]
    assert "wrong" in line and "mitsuba" in line
    assert "sub/mirrored.gltf" in proc.stderr


def test_serial_gives_the_same_json(boxes, two_jobs, tmp_path):
    proc = nmcompare(boxes, "--out", tmp_path, "--jobs", "1", *ASSET_FLAGS)
    assert proc.returncode == 1
    assert rows_without_seconds(read_rows(tmp_path)) == rows_without_seconds(two_jobs[2])


def test_a_dask_local_cluster_gives_the_same_json(boxes, two_jobs, tmp_path):
    import distributed  # in the dev extra, so CI runs this test

    from nmcompare.assets.asset import AssetOptions

    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        rows = library.validate_library(
            [boxes], tmp_path, AssetOptions(views=2, size=32), backend=client
        )
    assert rows_without_seconds(rows) == rows_without_seconds(two_jobs[2])
    assert rows == read_rows(tmp_path)


def test_a_crashing_worker_is_one_row_and_json_lines_go_to_stdout(boxes, tmp_path):
    env = {"NMCOMPARE_TEST_CRASH_ON": "plain.glb"}
    proc = nmcompare(boxes / "plain.glb", boxes / "broken.glb", "--out", tmp_path, "--json",
                     *ASSET_FLAGS, env=env)  # fmt: skip
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    assert rows == read_rows(tmp_path)
    assert [r["asset"] for r in rows] == ["broken.glb", "plain.glb"]
    assert "SIGSEGV" in rows[1]["error"] and "broken.glb" in rows[0]["error"]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--jobs", "0"), "--jobs"),
        (("--timeout", "-1"), "--timeout"),
        (("--memory-gib", "0"), "--memory-gib"),
        (("--dask", "nosuch://127.0.0.1:9"), "--dask"),
        (("--views", "-1"), "--views"),
        (("--renderer", "bogus"), "--renderer"),
        (("--normal-convention", "sideways"), "--normal-convention"),
    ],
)
def test_a_bad_command_line_is_exit_2_and_writes_nothing(boxes, tmp_path, args, words):
    proc = nmcompare(boxes, "--out", tmp_path / "out", *args)
    assert proc.returncode == 2, proc.stderr
    assert words in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_nothing_found_is_exit_2(tmp_path):
    (tmp_path / "empty").mkdir()
    for given in (tmp_path / "empty", f"{tmp_path}/*.glb"):
        proc = nmcompare(given, "--out", tmp_path / "out")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


def exits_without_a_row(path: Path, out_dir: Path, options) -> dict:
    """A worker that ends its process the way a C library's exit() would."""
    os._exit(3)


def test_a_worker_that_exits_is_one_error_row(folder, tmp_path):
    rows = library.validate_library(
        [folder / "quad.obj"], tmp_path, None, worker="test_library:exits_without_a_row"
    )
    assert rows[0]["verdict"] == "error"
    assert "exited with status 3" in rows[0]["error"], rows[0]["error"]


def test_sigterm_stops_every_worker(folder, tmp_path):
    """The parent's SIGTERM ends the run at once (exit 143) and takes its workers along."""
    import signal

    import psutil

    proc = subprocess.Popen(
        [sys.executable, "-m", "nmcompare", "validate", folder / "quad.obj",
         folder / "sub", "--out", tmp_path / "out"],
        env={**os.environ, "NMCOMPARE_TEST_HANG_ON": "quad.obj"},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    parent = psutil.Process(proc.pid)
    deadline = time.monotonic() + 120
    while not [p for p in parent.children() if "_child_main" in " ".join(p.cmdline())]:
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    workers = parent.children()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted" in err and "Traceback" not in err
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
    assert not (tmp_path / "out" / ".nmcompare.lock").exists()
    # The run's outputs are one set: assets that finished before the signal are not in OUT,
    # and the staging folder is gone (OUT, created by this run, is removed again).
    left = (
        sorted(p.name for p in (tmp_path / "out").iterdir()) if (tmp_path / "out").exists() else []
    )
    assert left == [], left
    assert "left as it was" in err


def test_a_worker_killed_mid_write_leaves_the_earlier_outputs(boxes, tmp_path):
    """SIGKILL right after the worker staged its file (the outputs module's test hook): the
    row says so, the earlier run's file is untouched, no temporary or lock is left."""
    args = (boxes / "plain.glb", boxes / "broken.glb", "--out", tmp_path, *ASSET_FLAGS)
    assert nmcompare(*args).returncode == 1
    earlier = (tmp_path / "plain_glb" / "plain.glb.asset.json").read_bytes()
    files = sorted(p.name for p in (tmp_path / "plain_glb").iterdir())  # the JSON, pictures
    proc = nmcompare(*args, env={"NMCOMPARE_TEST_SIGNAL_AT": "stage:plain.glb.asset.json:SIGKILL"})
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    plain = read_rows(tmp_path)[1]
    assert plain["verdict"] == "error" and "SIGKILL" in plain["error"]
    assert (tmp_path / "plain_glb" / "plain.glb.asset.json").read_bytes() == earlier
    assert "plain.glb.asset.json" in files and len(files) > 1
    assert sorted(p.name for p in (tmp_path / "plain_glb").iterdir()) == files


def test_the_report_links_every_asset_row_to_the_folder_the_library_wrote(tmp_path):
    """Names with spaces or a leading dot are sanitised into the folder name; the page's
    links must point at the pages report built in the folders that exist (one naming
    function for both), never at a folder."""
    from nmcompare.cli import main

    root = tmp_path / "lib"
    (root / "a b").mkdir(parents=True)
    write_box(root / "my crate.glb")
    write_box(root / "a b" / ".hidden.gltf")
    out = tmp_path / "out"
    proc = nmcompare(root, "--out", out, "--jobs", "1", *ASSET_FLAGS)
    assert proc.returncode == 0, proc.stderr
    assert main(["report", str(out)]) == 0
    html = (out / "index.html").read_text()
    links = sorted(set(re.findall(r'<a href="([^"#]+)/index.html">', html)))
    made = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert links == made and len(made) == 2, (links, made)
    assert all((out / link / "index.html").is_file() for link in links)
    assert not re.findall(r'<a href="[^"#]+/">', html)  # no link to a folder listing
