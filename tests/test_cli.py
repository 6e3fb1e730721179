"""The command line: outputs on disk, and bad input that costs nothing.

Each bad input must give exit status 2, one sentence on stderr that names the file,
no traceback, and must leave earlier outputs byte for byte as they were.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO, TEXTURES, scene_dict

from nmcompare.data import ROOT as DATA
from nmcompare.io import exr
from nmcompare.rendering.renderer import render
from nmcompare.scene.config import load_config

CLI = [sys.executable, "-m", "nmcompare"]


def run_cli(*args, cwd=None):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """One real CLI render (48x40, all modes), shared by the output tests."""
    folder = tmp_path_factory.mktemp("render")
    scene = scene_dict(
        objects=[
            {
                "mesh": "cube",
                "albedo": str(TEXTURES / "cube_diffuse.png"),
                "normal_map": str(TEXTURES / "cube_normal.png"),
            }
        ],
    )
    scene["camera"].update(width=48, height=40)
    import yaml

    config = folder / "scene.yaml"
    config.write_text(yaml.safe_dump(scene))
    out = folder / "out"
    proc = run_cli("render", config, "--out", out, "--spp", 2)
    assert proc.returncode == 0, proc.stderr
    return config, out, proc


def test_render_writes_layers_and_preview(rendered):
    config, out, proc = rendered
    channels, meta = exr.read_layers(out / "test.exr")
    modes = ["flat", "no_tangent", "mitsuba", "tbn"]
    expected = {f"{m}.{c}" for m in modes for c in "RGB"}
    expected |= {f"{m}.normal.{c}" for m in modes for c in "XYZ"}
    expected |= {"position.X", "position.Y", "position.Z", "uv.U", "uv.V", "object_id", "prim_id"}
    assert set(channels) == expected
    assert channels["tbn.R"].shape == (40, 48) and channels["tbn.R"].dtype == np.float32
    assert meta["spp"] == 2 and meta["variant"] == "llvm_ad_rgb"
    assert meta["modes"] == ",".join(modes)
    assert meta["config"] == config.read_text()
    assert all(meta[f"seconds.{m}"] > 0 for m in modes)
    assert meta["version.mitsuba"].startswith("3.9")
    normal = exr.stack(channels, "tbn.normal", "XYZ")
    hit = channels["object_id"] > 0
    assert 200 < hit.sum() < 40 * 48
    np.testing.assert_allclose(np.linalg.norm(normal[hit], axis=-1), 1.0, atol=1e-5)
    assert np.all(normal[~hit] == 0)
    from PIL import Image

    with Image.open(out / "test.png") as png:
        assert png.width > 4 * 48 and png.height > 2 * 40
    for mode in modes:
        assert mode in proc.stdout  # the table of modes and times
    assert not list(out.glob("*.tmp")), "no temporary file may be left behind"


def test_exr_values_read_back_exactly(rendered, tmp_path):
    """The layers hold exactly the arrays the renderer produced (same config, same seed)."""
    config, out, _ = rendered
    result = render(load_config(config), spp=2)
    path = exr.write_layers(
        tmp_path / "again.exr", exr.render_channels(result), exr.render_metadata(result, tmp_path)
    )
    channels, _ = exr.read_layers(path)
    for mode, image in result.modes.items():
        np.testing.assert_array_equal(exr.stack(channels, mode, "RGB"), image.radiance)
        np.testing.assert_array_equal(exr.stack(channels, f"{mode}.normal", "XYZ"), image.normal)
    np.testing.assert_array_equal(channels["prim_id"].astype(int) - 1, result.first_hit.prim_id)
    # The same seed gives the same image as the CLI run.
    first, _ = exr.read_layers(out / "test.exr")
    np.testing.assert_array_equal(first["tbn.G"], channels["tbn.G"])


def test_exr_header_holds_no_absolute_path(rendered):
    """`config_path` is relative to the output folder; no other attribute names a path
    (the YAML text in `config` is the user's own)."""
    config, out, _ = rendered
    _, meta = exr.read_layers(out / "test.exr")
    assert meta["config_path"] == "../scene.yaml"
    assert (out / meta["config_path"]).resolve() == config.resolve()
    for key, value in meta.items():
        if key != "config":
            assert str(config.parent) not in str(value) and not str(value).startswith("/"), key


def test_config_path_outside_any_shared_folder_is_its_name():
    assert exr.relative_config_path("/tmp/a/scene.yaml", "/tmp/b/out") == "../../a/scene.yaml"
    assert exr.relative_config_path("/home/alice/scene.yaml", "/srv/out") == "scene.yaml"


def bad_case(name, tmp_path):
    """(scene text or None, extra CLI args) for each kind of bad input."""
    import yaml

    good = scene_dict()
    text = yaml.safe_dump(good, sort_keys=False)

    def with_normal_map(value):
        scene = scene_dict()
        scene["objects"][0]["normal_map"] = value
        return yaml.safe_dump(scene, sort_keys=False)

    if name == "yaml_syntax":
        return text.replace("fov: 40", "fov: [40"), []
    if name == "unknown_key":
        return text.replace("albedo:", "albdo:"), []
    if name == "wrong_type":
        return text.replace("fov: 40", "fov: wide"), []
    if name == "zero_spp":
        return text.replace("spp: 4", "spp: 0"), []
    if name == "negative_size":
        return text.replace("width: 64", "width: -64"), []
    if name == "unknown_mode":
        return text.replace("- tbn", "- tbnn"), []
    if name == "unknown_mode_flag":
        return text, ["--modes", "flat,tbnn"]
    if name == "duplicate_mode_flag":
        return text, ["--modes", "flat,tbn,flat"]
    if name == "empty_out":
        return text, ["--out", ""]
    if name == "missing_texture":
        return with_normal_map("nope.png"), []
    if name == "unreadable_image":
        (tmp_path / "broken.png").write_bytes(b"not a png at all")
        return with_normal_map("broken.png"), []
    if name == "two_channel_normal_map":
        from PIL import Image

        Image.new("LA", (4, 4), (128, 255)).save(tmp_path / "la.png")
        return with_normal_map("la.png"), []
    if name == "nan_texels":
        import OpenEXR

        pixels = np.full((4, 4, 3), 0.5, np.float32)
        pixels[2, 1, 0] = np.nan
        with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"RGB": pixels}) as f:
            f.write(str(tmp_path / "nan.exr"))
        return with_normal_map("nan.exr"), []
    if name == "output_not_writable":
        (tmp_path / "blocker").write_text("a file where the output folder should go")
        return text, ["--out", tmp_path / "blocker" / "out"]
    if name == "missing_scene":
        return None, []
    if name in ("mesh_without_uvs", "nan_vertex_mesh", "supplied_without_tangents"):
        quad = "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\n"
        if name == "mesh_without_uvs":
            body = quad + "f 1 2 3 4\n"
        else:
            body = quad.replace("v 1 1 0", "v 1 nan 0" if name == "nan_vertex_mesh" else "v 1 1 0")
            body += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n"
        (tmp_path / "quad.obj").write_text(body)
        scene = scene_dict()
        scene["objects"][0]["mesh"] = "quad.obj"
        if name == "supplied_without_tangents":
            scene["objects"][0]["tangents"] = "supplied"
        return yaml.safe_dump(scene, sort_keys=False), []
    if name == "misspelt_required_key":
        return text.replace("objects:", "objcts:"), []
    if name == "albedo_two_numbers":
        scene = scene_dict()
        scene["objects"][0]["albedo"] = [0.5, 0.25]
        return yaml.safe_dump(scene, sort_keys=False), []
    if name == "infinite_origin":
        return text.replace("- 3.0\n", "- .inf\n", 1), []
    if name == "up_along_view":
        scene = scene_dict()
        scene["camera"]["up"] = [3.0, 2.5, 4.0]
        return yaml.safe_dump(scene, sort_keys=False), []
    if name == "duplicate_key":
        return text + "modes: [tbn]\n", []
    if name == "normal_scale_cancels":
        scene = scene_dict()
        scene["objects"][0].update(normal_map=[1.0, 0.5, 0.5], normal_scale=0.0)
        return yaml.safe_dump(scene, sort_keys=False), []
    raise AssertionError(name)


BAD = [
    "yaml_syntax",
    "unknown_key",
    "wrong_type",
    "zero_spp",
    "negative_size",
    "unknown_mode",
    "unknown_mode_flag",
    "duplicate_mode_flag",
    "empty_out",
    "missing_texture",
    "unreadable_image",
    "two_channel_normal_map",
    "nan_texels",
    "output_not_writable",
    "missing_scene",
    "mesh_without_uvs",
    "nan_vertex_mesh",
    "supplied_without_tangents",
    "misspelt_required_key",
    "albedo_two_numbers",
    "infinite_origin",
    "up_along_view",
    "duplicate_key",
    "normal_scale_cancels",
]

EXPECTED_WORDS = {
    "yaml_syntax": ["scene.yaml:", "YAML error"],
    "unknown_key": ["scene.yaml:", "'albdo'", "did you mean 'albedo'"],
    "wrong_type": ["scene.yaml:", "camera.fov", "'wide'"],
    "zero_spp": ["scene.yaml:", "render.spp", "greater than 0"],
    "negative_size": ["scene.yaml:", "camera.width", "-64"],
    "unknown_mode": ["scene.yaml:", "'tbnn'", "'tbn'"],
    "unknown_mode_flag": ["--modes", "'tbnn'", "scene.yaml"],
    "duplicate_mode_flag": ["--modes", "'flat' twice", "scene.yaml", "listed once"],
    "empty_out": ["--out is empty", "--out out"],
    "missing_texture": ["scene.yaml:", "nope.png", "not found", "resolved to"],
    "unreadable_image": ["scene.yaml", "broken.png", "cannot read"],
    "two_channel_normal_map": ["scene.yaml", "la.png", "channel", "3 (RGB)"],
    "nan_texels": ["scene.yaml", "nan.exr", "NaN", "row 2, column 1"],
    "output_not_writable": ["blocker", "cannot be created"],
    "missing_scene": ["scene.yaml", "no such scene file"],
    "mesh_without_uvs": ["scene.yaml", "quad.obj", "UV"],
    "nan_vertex_mesh": ["scene.yaml", "quad.obj", "vertex"],
    "supplied_without_tangents": ["scene.yaml", "quad.obj", "tangents: mikktspace"],
    "misspelt_required_key": ["scene.yaml:", "'objcts'", "did you mean 'objects'"],
    "albedo_two_numbers": ["scene.yaml:", "objects[0].albedo", "3 numbers"],
    "infinite_origin": ["scene.yaml:", "camera.origin[0]", "finite"],
    "up_along_view": ["scene.yaml:", "camera.up", "parallel"],
    "duplicate_key": ["scene.yaml:", "'modes' appears twice"],
    "normal_scale_cancels": ["scene.yaml", "normal_map", "zero vector", "normal_scale 0"],
}


@pytest.mark.parametrize("case", BAD)
def test_bad_input_is_one_sentence_and_touches_nothing(case, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    earlier = {"test.exr": b"earlier exr bytes", "test.png": b"earlier png bytes"}
    for name, data in earlier.items():
        (out / name).write_bytes(data)
    text, extra = bad_case(case, tmp_path)
    config = tmp_path / "scene.yaml"
    if text is not None:
        config.write_text(text)
    args = ["render", config, "--out", out, *extra] if "--out" not in extra else [
        "render", config, *extra
    ]  # fmt: skip
    proc = run_cli(*args)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    message = proc.stderr.strip()
    assert "Traceback" not in proc.stderr and message.count("\n") == 0, message
    for word in EXPECTED_WORDS[case]:
        assert word in message, f"{word!r} missing from: {message}"
    for name, data in earlier.items():
        assert (out / name).read_bytes() == data
    assert sorted(p.name for p in out.iterdir()) == sorted(earlier)


def test_help_runs_from_the_repository():
    proc = run_cli("--help", cwd=REPO)
    assert proc.returncode == 0 and "render" in proc.stdout


def test_cuda_variant_without_gpu_is_a_clear_error(write_scene, tmp_path):
    import drjit as dr

    from nmcompare.core.backend import load_mitsuba

    load_mitsuba()
    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("a CUDA GPU is present")
    scene = scene_dict()
    scene["render"]["variant"] = "cuda_ad_rgb"
    proc = run_cli("render", write_scene(scene), "--out", tmp_path / "out")
    assert proc.returncode == 2
    assert "scene.yaml" in proc.stderr and "NVIDIA GPU" in proc.stderr
    assert "llvm_ad_rgb" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["inf", "nan", "-inf", "180", "0"])
def test_validate_refuses_a_tolerance_that_decides_nothing(value, tmp_path):
    """Angles lie in [0, 180]: inf, NaN or 180 would make every mode agree."""
    proc = run_cli(
        "validate", DATA / "scenes" / "cube.yaml", f"--tolerance={value}", "--out", tmp_path
    )
    assert proc.returncode == 2, proc.stderr
    assert f"--tolerance {float(value)} is not valid" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert not list(tmp_path.iterdir())


def synthetic_report():
    """50 islands: 20 mirrored with green flipped, 4 swapped (1 mirrored), 26 agreeing."""
    from nmcompare.checks.validate import AngleStats, ModeReport, ValidationReport

    islands, causes = {}, {}
    green = "green flipped: a lost handedness sign (mirrored UVs) or a DirectX map read as OpenGL"
    for i in range(50):
        mirrored = i < 20 or i == 20
        name = f"object 0 / island {i}{' (mirrored)' if mirrored else ''}"
        p99 = 80.0 + i if i < 20 else (30.0 + i if i < 24 else 0.1)
        islands[name] = AngleStats(100 + i, p99 / 2, p99 * 0.9, p99, p99 + 1, 0.5 if i < 24 else 0)
        if i < 20:
            causes[name] = green
        elif i < 24:
            causes[name] = "tangent and bitangent swapped"
    overall = AngleStats(6000, 30.0, 90.0, 95.0, 100.0, 0.48)
    mode = ModeReport("mitsuba", overall, {"object 0": overall}, islands, False, diagnosis=causes)
    tbn = ModeReport(
        "tbn",
        AngleStats(6000, 0.01, 0.02, 0.03, 0.1, 0.0),
        {},
        {"object 0 / island 0": overall},
        True,
    )
    return ValidationReport("many", 0.5, {"mitsuba": mode, "tbn": tbn})


def printed(items) -> str:
    from rich.console import Console

    console = Console(width=200, record=True, file=open(os.devnull, "w"))
    for item in items:
        console.print(item, markup=False) if isinstance(item, str) else console.print(item)
    return console.export_text()


def test_validate_summary_groups_islands_by_cause():
    from nmcompare.cli.validate import terminal_report
    from nmcompare.present import validation as report_mod

    report = synthetic_report()
    r = report.modes["mitsuba"]
    assert report_mod.cause_groups(r) == [
        (20, 20, r.diagnosis["object 0 / island 0 (mirrored)"]),
        (4, 1, "tangent and bitangent swapped"),
    ]
    worst = [name for name, _ in report_mod.worst_islands(r)]
    assert worst == [f"object 0 / island {i} (mirrored)" for i in (19, 18, 17, 16, 15)]
    text = printed(terminal_report(report))
    assert "mitsuba: 24 of 50 UV islands disagree, by likely cause:" in text
    assert "  20 mirrored islands: green flipped: a lost handedness sign" in text
    assert "  4 islands (1 mirrored): tangent and bitangent swapped" in text
    assert "worst 5 of 50 UV islands" in text
    assert "island 14 " not in text and "island 30" not in text  # neither worst nor listed
    assert len(text.splitlines()) < 45
    verbose = printed(terminal_report(report, verbose=True))
    assert all(f"island {i}" in verbose for i in range(50))
    assert "mitsuba / object 0 / island 21: tangent and bitangent swapped" in verbose


def test_validate_summary_on_the_mirrored_panel(tmp_path):
    """scenes/mirrored.yaml at a fifth of its size, through the CLI."""
    import yaml

    scene = yaml.safe_load((DATA / "scenes" / "mirrored.yaml").read_text())
    for key in ("mesh", "albedo", "normal_map"):
        scene["objects"][0][key] = str((DATA / "scenes" / scene["objects"][0][key]).resolve())
    scene["camera"].update(width=128, height=80)
    config = tmp_path / "mirrored.yaml"
    config.write_text(yaml.safe_dump(scene))
    proc = run_cli("validate", config, "--out", tmp_path / "v")
    assert proc.returncode == 1, proc.stderr
    assert "mitsuba: 1 of 2 UV islands disagree, by likely cause:" in proc.stdout
    assert "  1 mirrored island: green flipped" in proc.stdout
    assert "per disagreeing island" not in proc.stdout  # that is --verbose
    verbose = run_cli("validate", config, "--out", tmp_path / "v", "--verbose")
    assert verbose.returncode == 1
    assert "mitsuba / object 0 / island 1 (mirrored): green flipped" in verbose.stdout
    assert "tbn: per object and UV island" in verbose.stdout
    assert sorted(p.name for p in (tmp_path / "v").iterdir()) == [
        "mirrored.validate.exr",
        "mirrored.validate.mitsuba.png",
        "mirrored.validate.tbn.png",
    ]
