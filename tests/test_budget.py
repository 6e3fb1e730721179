"""Rendering in passes, and the memory estimate that refuses a job before it starts."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import scene_dict

from nmcompare.core import budget
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.rendering.renderer import render, render_passes
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import MAX_SPP, load_config
from nmcompare.scene.prepare import prepare_objects

SIZE = 48  # pixels per side: small, but enough pixels for image-level statistics


def noisy_scene(write_scene, **camera):
    """A cube under a constant and a directional light: the constant light makes every
    pixel noisy (cosine-weighted sky visibility), so variances can be compared."""
    scene = scene_dict(
        lights=[
            {"type": "constant", "radiance": [0.8, 0.8, 0.8]},
            {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
        ],
        modes=["flat"],
    )
    scene["camera"].update(width=SIZE, height=SIZE, **camera)
    config = load_config(write_scene(scene))
    return config, prepare_objects(config)


@pytest.fixture
def flat_scene(write_scene):
    config, objects = noisy_scene(write_scene)
    mi = load_mitsuba(config.scene.render.variant)
    scene, _ = build_scene(mi, config, objects, "flat")
    return mi, scene


def test_pass_plan_covers_spp_with_equal_passes_and_distinct_seeds():
    sizes = list(budget.plan_passes(1024 * 1024, 4096))
    assert list(budget.plan_passes(1000, 10_000, max_samples=1000 * 3000)) == [2500] * 4
    odd = list(budget.plan_passes(1000, 10_001, max_samples=1000 * 3000))
    assert sum(odd) == 10_001 and max(odd) - min(odd) == 1
    assert sum(sizes) == 4096 and max(sizes) * 1024 * 1024 <= budget.MAX_PASS_SAMPLES
    assert sizes == [1024] * 4  # 2^30 samples each
    assert list(budget.plan_passes(512 * 512, 64)) == [64]  # fits: one pass
    many = list(budget.plan_passes(100, 1000, max_samples=100 * 7))
    assert sum(many) == 1000 and max(many) <= 7
    assert len({n & (n - 1) == 0 for n in many}) == 1  # one Mitsuba kernel for all passes
    seeds = [budget.pass_seed(5, k) for k in range(100_000)]
    assert seeds[0] == 5 and len(set(seeds)) == len(seeds)
    assert all(0 <= budget.pass_seed(2**32 - 1, k) < 2**32 for k in range(10))
    huge = budget.plan_passes(16384 * 16384, MAX_SPP)  # 5e8 passes, held as three numbers
    assert len(huge) == 2**29 and huge.largest == 4 and huge.base == 3  # {3, 4}: two kernels


def test_one_pass_is_exactly_one_mitsuba_render(flat_scene):
    mi, scene = flat_scene
    ours = render_passes(mi, scene, 16, seed=3)
    theirs = np.array(mi.render(scene, spp=16, seed=3), dtype=np.float32)
    np.testing.assert_array_equal(ours, theirs)


def test_two_half_passes_match_one_pass_statistics(flat_scene):
    """Two 32-spp passes against one 64-spp pass: same mean and same per-pixel variance.

    Under the null the difference of the two images is distributed like the difference of
    two independent one-pass renders (seeds 1000, 2000), whose spread is the yardstick.
    Summing instead of averaging doubles the mean; reusing a seed doubles the variance."""
    mi, scene = flat_scene
    split = render_passes(mi, scene, 64, seed=7, max_pass_samples=SIZE * SIZE * 32)
    one = render_passes(mi, scene, 64, seed=1000)
    other = render_passes(mi, scene, 64, seed=2000)
    assert not np.array_equal(split, render_passes(mi, scene, 64, seed=7))
    # one value per pixel (R = G = B under grey light), on pixels with noise (not the sky)
    noisy = (one != other)[..., :3].any(-1)
    assert noisy.sum() > 500
    null = (one - other)[noisy, :3].mean(-1).astype(np.float64)
    diff = (split - one)[noisy, :3].mean(-1).astype(np.float64)
    z = diff.mean() / (null.std() / np.sqrt(diff.size))
    assert abs(z) < 4.0, z
    ratio = diff.var() / null.var()  # about 1.5 if both passes reused one seed
    assert 0.8 < ratio < 1.25, ratio
    # the mean radiance itself, against its standard error
    assert abs(split.mean() - one.mean()) < 4.0 * null.std() / np.sqrt(null.size) + 1e-7


def test_splitting_is_deterministic_and_uses_several_passes(flat_scene, monkeypatch):
    mi, scene = flat_scene
    calls = []
    real = mi.render

    def spy(scene_, spp, seed, integrator=None):
        calls.append((spp, seed))
        return real(scene_, spp=spp, seed=seed, integrator=integrator)

    monkeypatch.setattr(mi, "render", spy)
    first = render_passes(mi, scene, 10, seed=1, max_pass_samples=SIZE * SIZE * 3)
    # at most 3 per pass; [3, 3, 2, 2] would mix power-of-two and other pass sizes
    assert [spp for spp, _ in calls] == [2, 2, 2, 2, 2]
    assert len({seed for _, seed in calls}) == 5 and calls[0][1] == 1
    second = render_passes(mi, scene, 10, seed=1, max_pass_samples=SIZE * SIZE * 3)
    np.testing.assert_array_equal(first, second)


def test_a_second_pass_compiles_no_kernel(flat_scene):
    import drjit as dr

    mi, scene = flat_scene
    render_passes(mi, scene, 6, seed=0, max_pass_samples=SIZE * SIZE * 3)  # warm
    dr.kernel_history()  # clears it
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        render_passes(mi, scene, 6, seed=11, max_pass_samples=SIZE * SIZE * 3)
        history = dr.kernel_history()
    jit = [k for k in history if k["type"] == dr.KernelType.JIT]
    assert jit and all(k["cache_hit"] for k in jit)


def test_render_in_passes_through_render(write_scene):
    config, objects = noisy_scene(write_scene)
    result = render(config, spp=6, objects=objects, max_pass_samples=SIZE * SIZE * 2)
    assert result.spp == 6 and np.isfinite(result.modes["flat"].radiance).all()


def test_estimate_is_linear_in_pixels_and_modes():
    one = budget.estimate(256, 256, 1).images
    assert budget.estimate(512, 256, 1).images == 2 * one
    assert budget.estimate(512, 512, 1).images == 4 * one
    # per mode: the images kept (render phase) or also their EXR/PNG copies (write phase)
    steps = [budget.estimate(256, 256, m).images for m in range(1, 9)]
    grow = [b - a for a, b in itertools.pairwise(steps)]
    assert min(grow) >= budget.KEPT_PER_MODE * 256 * 256
    assert grow == sorted(grow) and len(set(grow[-3:])) == 1  # the write phase rules there
    assert steps[7] <= 8 * steps[0]  # no worse than linear from one mode
    assert budget.estimate(64, 64, 1, texels=1000).textures == 1000 * budget.TEXEL_BYTES


def test_job_over_available_memory_is_refused_in_one_sentence(write_scene, monkeypatch):
    config, objects = noisy_scene(write_scene)
    job = budget.estimate_job(config, ["flat"], 4, objects)
    monkeypatch.setattr(budget, "_rss_bytes", lambda: 0)
    budget.check_fits(job, "scene.yaml", available=job.total)  # fits exactly: no error
    with pytest.raises(UserError) as err:
        budget.check_fits(job, "scene.yaml", available=job.total // 2)
    message = str(err.value)
    assert message.count(". ") == 0 and message.endswith(".")
    for words in ("needs about", "GiB", "available", "camera.width", "--modes", "textures"):
        assert words in message

    monkeypatch.setattr(budget, "available_bytes", lambda: 2**20)
    started = []
    monkeypatch.setattr("nmcompare.rendering.renderer.load_mitsuba", lambda *a: started.append(a))
    with pytest.raises(UserError, match="needs about"):
        render(config, objects=objects)
    assert not started  # refused before any Mitsuba work


def test_largest_image_is_refused_on_24_gib(write_scene, monkeypatch):
    config, objects = noisy_scene(write_scene)
    config.scene.camera.width = config.scene.camera.height = 16384
    monkeypatch.setattr(budget, "_rss_bytes", lambda: 0)
    job = budget.estimate_job(config, ["flat"], 1, objects)
    assert job.total > 24 * 2**30  # by the model: 214 B/px x 2^28 px
    with pytest.raises(UserError, match=r"needs about \d+\.\d GiB"):
        budget.check_fits(job, str(config.path), available=24 * 2**30)
    config.scene.camera.width = config.scene.camera.height = 1024
    budget.check_fits(budget.estimate_job(config, ["flat"], 1, objects), "x", 24 * 2**30)


def test_available_bytes_reads_the_smallest_limit(monkeypatch):
    files = {
        "/proc/meminfo": "MemTotal: 100 kB\nMemAvailable:   8000000 kB\n",
        "/sys/fs/cgroup/memory.max": "4000000000\n",
        "/sys/fs/cgroup/memory.current": "1000000000\n",
    }
    monkeypatch.setattr(budget, "_read", files.get)
    assert budget.available_bytes() == 3_000_000_000
    files["/sys/fs/cgroup/memory.max"] = "max\n"
    assert budget.available_bytes() == 8_000_000 * 1024
    monkeypatch.setattr(budget, "_read", lambda path: None)
    assert budget.available_bytes() is None


def test_spp_above_the_supported_total_is_refused(write_scene):
    text = write_scene(scene_dict(render={"spp": MAX_SPP + 1}))
    with pytest.raises(UserError, match=r"render\.spp"):
        load_config(text)
    config, objects = noisy_scene(write_scene)
    with pytest.raises(UserError, match="supported"):
        render(config, spp=MAX_SPP + 1, objects=objects)


def test_validate_is_refused_before_any_output_when_it_cannot_fit(
    write_scene, monkeypatch, capsys, tmp_path
):
    """validate holds eight raster targets per pixel on top of the traced layers: its
    estimate is larger than render's, and a job over what is free writes nothing."""
    from nmcompare import cli

    config, objects = noisy_scene(write_scene)
    modes = ["tbn"]
    traced = budget.estimate_job(config, modes, 1, objects).total
    validating = budget.estimate_job(config, modes, 1, objects, validate=True).total
    assert validating > traced
    monkeypatch.setattr(budget, "_rss_bytes", lambda: 0)
    monkeypatch.setattr(budget, "available_bytes", lambda: (traced + validating) // 2)
    out = tmp_path / "out"
    assert cli.main(["validate", str(config.path), "--out", str(out)]) == 2
    assert "needs about" in capsys.readouterr().err
    assert not out.exists()


def test_a_tall_image_gets_a_bounded_heatmap_page(tmp_path):
    """16 x 16384 pixels: the page follows the shape but stays at most ~4060 px tall."""
    import types

    from nmcompare.checks.validate import AngleStats
    from nmcompare.present import validation as report_mod

    h, w = 16384, 16
    normals = np.zeros((h, w, 3), np.float32)
    normals[..., 2] = 1
    stats = AngleStats(1, 0.0, 0.0, 0.0, 0.0, 0.0)
    fake = types.SimpleNamespace(
        compared=np.ones((h, w), bool),
        normal_images={"raster": normals, "tbn": normals},
        angle_images={"tbn": np.zeros((h, w), np.float32)},
        modes={"tbn": types.SimpleNamespace(overall=stats, agrees=True)},
        scene="tall",
        tolerance=0.5,
    )
    path = tmp_path / "tall.png"
    report_mod.save_heatmap(path, fake, "tbn")
    import png

    width, height, _, _ = png.Reader(filename=str(path)).read()
    assert height <= 100 * (report_mod.HEATMAP_MAX_HEIGHT_IN + 0.6) + 1 and width == 1200


def test_textures_that_cannot_fit_are_refused_before_they_are_decoded(
    write_scene, monkeypatch, capsys, tmp_path
):
    """The estimate after loading comes too late for many large images: each image's size
    is read from its header first, and the one that tips the scene's textures over what is
    free is refused, undecoded, in one sentence naming it (render: exit 2, nothing written)."""
    from PIL import Image

    from nmcompare import cli
    from nmcompare.io import textures

    side = 64
    for name in ("albedo.png", "normal.png"):
        Image.new("RGB", (side, side), (128, 128, 255)).save(tmp_path / name)
    obj = {"mesh": "cube", "albedo": "albedo.png", "normal_map": "normal.png"}
    path = write_scene(scene_dict(objects=[obj], modes=["tbn"]))
    one = budget.BASE_BYTES + side * side * budget.TEXEL_BYTES
    monkeypatch.setattr(budget, "_rss_bytes", lambda: 0)
    monkeypatch.setattr(budget, "available_bytes", lambda: one + side * side)  # one fits
    decoded, real = [], textures._read_raw
    monkeypatch.setattr(textures, "_read_raw", lambda p, w: decoded.append(p) or real(p, w))
    with pytest.raises(UserError) as err:
        prepare_objects(load_config(path))
    message = str(err.value)
    assert message.startswith(f"{path}: objects[0].normal_map: with image ")
    assert "normal.png" in message and "2 distinct texture(s)" in message
    assert message.count(". ") == 0 and message.endswith(".")
    assert [p.name for p in decoded] == ["albedo.png"]  # the normal map was never decoded
    out = tmp_path / "out"
    assert cli.main(["render", str(path), "--out", str(out)]) == 2
    assert "distinct texture(s)" in capsys.readouterr().err
    assert not out.exists()
    # With room for both, both load.
    monkeypatch.setattr(budget, "available_bytes", lambda: one + side * side * budget.TEXEL_BYTES)
    assert prepare_objects(load_config(path))[0].normal_map.shape == (side, side, 3)
