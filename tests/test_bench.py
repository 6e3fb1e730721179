"""`nmcompare bench`: Monte Carlo sanity, kernel reuse, the reference cache and the outputs.

Every render here is 32x32 at 1 to 4 spp (references a few hundred spp).
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from conftest import scene_dict

from nmcompare import modes as modes_registry
from nmcompare.checks import bench
from nmcompare.cli import main
from nmcompare.core import metrics
from nmcompare.core.backend import load_mitsuba
from nmcompare.data import ROOT as DATA
from nmcompare.rendering.plan import PLANS, make_plan
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects

SMALL = {
    "origin": [2.2, 1.8, 2.9],  # the cube fills most of the frame: most pixels are noisy
    "target": [0.0, 0.0, 0.0],
    "up": [0.0, 1.0, 0.0],
    "fov": 40,
    "width": 32,
    "height": 32,
}


def environment_scene(write_scene, name="env.yaml", **objects):
    """Noise-dominated: a flat cube under a constant environment only."""
    obj = {"mesh": "cube", "albedo": [0.5, 0.5, 0.5], **objects}
    return write_scene(
        scene_dict(
            camera=SMALL,
            objects=[obj],
            lights=[{"type": "constant", "radiance": [1.0, 1.0, 1.0]}],
            modes=["flat"],
        ),
        name,
    )


@pytest.fixture(scope="module")
def sanity(tmp_path_factory):
    """flat, plan auto, spp 1 and 4, 8 seeds, against its converged reference."""
    folder = tmp_path_factory.mktemp("sanity")
    path = folder / "env.yaml"
    import yaml

    obj = {"mesh": "cube", "albedo": [0.5, 0.5, 0.5]}
    scene = scene_dict(
        camera=SMALL,
        objects=[obj],
        lights=[{"type": "constant", "radiance": [1.0, 1.0, 1.0]}],
        modes=["flat"],
    )
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    cache = bench.ReferenceCache(folder / "cache")
    result = bench.run_bench(
        load_config(path), ["flat"], ("auto",), seeds=8, cache=cache, spps=[1, 4],
        flip=False, tangents=False,
    )  # fmt: skip
    return result


def test_rmse_falls_by_two_per_4x_spp(sanity):
    """RMSE ~ 1/sqrt(spp): per seed, RMSE(1 spp) / RMSE(4 spp) = 2 up to noise. The
    ratio's standard error over the 8 seeds (measured: 2.04 +- 0.035) must be
    small enough that the 2 +- 0.3 window is a reliable test, not luck."""
    rmse = {(r["spp"], r["seed"]): r["rmse"] for r in sanity.rows}
    ratios = np.array([rmse[(1, k)] / rmse[(4, k)] for k in range(8)])
    se = ratios.std(ddof=1) / math.sqrt(len(ratios))
    assert se < 0.1, se
    assert abs(ratios.mean() - 2.0) < 0.3, (ratios.mean(), se)


def test_bias_of_flat_against_itself_is_near_zero(sanity):
    """Against its own reference flat has no bias: MSE minus the seeds' variance (and the
    reference's) leaves only estimation noise. With 8 seeds over ~1000 pixels that noise
    is a few percent of the MSE, so the bias estimate stays under 0.4 x RMSE (measured 0.10
    at 4 spp; it would be ~RMSE if the variance were not subtracted)."""
    for point in sanity.points:
        assert point["bias"] < 0.4 * point["rmse"], point
    ref = sanity.references[0]
    assert ref["ratio"] < bench.REF_RATIO, ref  # the reference's own noise is small enough


def test_bias_estimate_finds_a_known_offset():
    rng = np.random.default_rng(1)
    reference = np.full((32, 32, 3), 0.5, np.float32)
    images = [reference + 0.05 + rng.normal(0, 0.1, reference.shape) for _ in range(8)]
    mse = np.mean([metrics.mse(im, reference) for im in images])
    estimate = metrics.bias(mse, metrics.seed_variance(images))
    assert abs(estimate - 0.05) < 0.01, estimate  # noise 0.1 per pixel, bias 0.05


def test_metrics_against_hand_values():
    ref = np.full((2, 2, 3), 1.0, np.float32)
    img = ref + np.array([0.1, 0.0, 0.0], np.float32)
    assert math.isclose(metrics.rmse(img, ref), math.sqrt(0.01 / 3), rel_tol=1e-5)
    assert math.isclose(metrics.relmse(img, ref), 0.01 / 1.01**2 / 3, rel_tol=1e-5)


def test_flip_refuses_bad_input_without_exiting():
    """flip_evaluator calls sys.exit on bad input: NaN, negative or mis-shaped images
    give NaN here (and a valid pair gives a FLIP error in (0, 1])."""
    ref = np.full((16, 16, 3), 0.5, np.float32)
    bad = ref.copy()
    bad[0, 0, 0] = np.nan
    assert math.isnan(metrics.flip_hdr(bad, ref))
    assert math.isnan(metrics.flip_hdr(-ref, ref))
    assert math.isnan(metrics.flip_hdr(ref[..., :2], ref))
    assert 0 < metrics.flip_hdr(ref * 2.0, ref) <= 1


@pytest.mark.parametrize("mode", modes_registry.NAMES)
def test_another_spp_and_seed_compile_no_kernel(write_scene, mode):
    """A second render of the same scene at another spp and seed launches only cached
    kernels, in every mode and plan (spp and seed reach the kernels as opaque values)."""
    path = write_scene(
        scene_dict(
            camera=SMALL,
            objects=[{"mesh": "cube", "albedo": [0.5, 0.5, 0.5], "normal_map": [0.6, 0.5, 0.9]}],
            lights=[
                {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
                {"type": "constant", "radiance": [0.1, 0.1, 0.1]},
            ],
            modes=[mode],
        )
    )
    config = load_config(path)
    objects = prepare_objects(config)
    mi = load_mitsuba(config.scene.render.variant)
    for name in PLANS:
        plan = make_plan(config, objects, [mode], name, command="bench")
        scene, _ = build_scene(mi, config, objects, mode, plan=plan)
        bench.timed_render(mi, scene, 1, [0])
        _, timing = bench.timed_render(mi, scene, 4, [12345])
        assert timing.kernels > 0
        assert timing.compiled == 0, (mode, name, timing)


def tiny_cli(monkeypatch, path, out, cache, *extra):
    """`nmcompare bench --quick` at 32x32 and spp 1..4."""
    monkeypatch.setattr(bench, "QUICK_MAX_SPP", 4)
    monkeypatch.setattr(bench, "QUICK_SIZE", 32)
    args = ["bench", str(path), "--out", str(out), "--cache", str(cache), "--quick", *extra]
    return main(args)


def test_cli_writes_schema_and_tables_and_hits_the_cache(
    write_scene, tmp_path, monkeypatch, capsys
):
    path = write_scene(
        scene_dict(
            camera=SMALL,
            objects=[{"mesh": "cube", "albedo": [0.5, 0.5, 0.5], "normal_map": [0.6, 0.5, 0.9]}],
            lights=[
                {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
                {"type": "constant", "radiance": [0.2, 0.2, 0.2]},
            ],
            modes=["flat", "tbn"],
        )
    )
    out, cache = tmp_path / "out", tmp_path / "cache"
    assert tiny_cli(monkeypatch, path, out, cache) == 0
    first = capsys.readouterr()
    assert "equal time" in first.out and "equal error" in first.out
    assert "tangent error against mikktspace" in first.out
    references = 4 + (bench.TRUTH_MODE in modes_registry.REGISTRY)  # + the geometry truth
    assert first.err.count("reference ") == references and "rendered" in first.err
    if bench.TRUTH_MODE not in modes_registry.REGISTRY:
        assert "skipped error (b) against the truth: no mode named displaced" in first.out

    lines = (out / "bench.csv").read_text().splitlines()
    header = [line for line in lines if line.startswith("#")]
    assert [h.split(":")[0] for h in header] == [
        "# scene", "# scene_hash", "# size", "# machine", "# versions",
    ]  # fmt: skip
    rows = list(csv.DictReader(line for line in lines if not line.startswith("#")))
    assert tuple(rows[0]) == bench.CSV_COLUMNS
    # one row per mode, plan, spp, seed: 2 x 2 x 2 x 4
    keys = {(r["mode"], r["plan"], r["spp"], r["seed"]) for r in rows}
    assert len(rows) == len(keys) == 32
    for r in rows:
        assert float(r["seconds"]) > 0 and float(r["rmse"]) > 0 and 0 < float(r["flip"]) < 1
        assert int(r["kernels_compiled"]) == 0  # warm: the first render is not a row
        total = float(r["tracing_s"]) + float(r["compile_s"]) + float(r["execution_s"])
        assert total == pytest.approx(float(r["seconds"]), rel=1e-6, abs=1e-6) or (
            float(r["tracing_s"]) == 0
        )
    data = json.loads((out / "bench.json").read_text())
    assert data["header"]["scene_hash"] == header[1].split('"')[1]
    assert set(data["header"]["versions"]) >= {"nmcompare", "mitsuba", "drjit", "flip-evaluator"}
    assert len(data["points"]) == 8 and len(data["rows"]) == 32
    assert set(data["tables"]["equal_error"]["seconds"]) == {
        f"{m}/{p}" for m in ("flat", "tbn") for p in ("auto", "full")
    }
    assert data["tangents"]["triangles"] >= 100_000
    if bench.TRUTH_MODE in modes_registry.REGISTRY:  # one light per face against the relief
        assert "against the relief, one light per face" in first.out
        assert len(data["truth_lights"]["rows"]) == 3 * 3 * 4  # elevations x faces x modes
    assert (out / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    assert tiny_cli(monkeypatch, path, out, cache) == 0  # same scene: every reference cached
    second = capsys.readouterr()
    assert "rendered" not in second.err and second.err.count(": cached (") == references
    data = json.loads((out / "bench.json").read_text())
    assert all(r["cached"] for r in data["references"])


def test_cache_key_follows_what_changes_the_image(write_scene, tmp_path):
    """Same scene: no reference rendered; another albedo: every reference rendered. (No
    normal map: tbn cannot differ from flat and is skipped with that reason.)"""

    def run(albedo):
        path = environment_scene(write_scene, albedo=albedo)
        cache = bench.ReferenceCache(tmp_path / "cache")
        result = bench.run_bench(
            load_config(path), ["flat", "tbn"], ("auto",), cache=cache, spps=[1, 4],
            flip=False, tangents=False,
        )  # fmt: skip
        assert result.skipped["tbn/auto"] == "same as flat (no normal map)"
        assert {p["mode"] for p in result.points} == {"flat"}
        return cache

    assert run([0.5, 0.5, 0.5]).rendered == 1
    again = run([0.5, 0.5, 0.5])
    assert (again.rendered, again.hits) == (0, 1)
    assert run([0.4, 0.5, 0.5]).rendered == 1


def test_equal_time_and_equal_error_on_a_known_curve():
    """error = 0.1 / sqrt(seconds) (pure noise) and a curve with a bias floor of 0.05."""
    points = []
    for s in (1.0, 4.0, 16.0):
        points.append(
            {"mode": "a", "plan": "auto", "seconds": s, "rmse": 0.1 / s**0.5, "bias": 0.0}
        )
        e = math.sqrt(0.05**2 + 0.01 / s)
        points.append({"mode": "b", "plan": "auto", "seconds": s, "rmse": e, "bias": 0.05})
    et = bench.equal_time(points, n=3)
    for t, (err, mark) in zip(et["seconds"], et["errors"]["a/auto"], strict=True):
        assert (err, mark) == (pytest.approx(0.1 / t**0.5, rel=1e-9), "")
    assert bench.error_at(np.array([1.0, 4.0]), np.array([0.1, 0.05]), 0.0, 16.0) == (
        pytest.approx(0.025),
        "~",
    )  # past the last point: MSE falls like 1/seconds
    ee = bench.equal_error(points, targets=[0.05, 0.01])
    assert bench._floors(points, "rmse") == {"a/auto": 0.0, "b/auto": 0.05}
    (s1, m1), (s2, m2) = ee["seconds"]["a/auto"]
    assert (s1, m1) == (pytest.approx(4.0), "")  # measured: interpolated
    assert (s2, m2) == (pytest.approx(100.0), "~")  # below the measured range: the 1/t model
    assert ee["seconds"]["b/auto"][0] == (None, "never")  # its bias floor is the target


def test_tangent_angles():
    t = np.zeros((2, 3, 4), np.float32)
    t[..., 0], t[..., 3] = 1.0, 1.0
    other = t.copy()
    other[0, :, :3] = [0.0, 1.0, 0.0]  # 90 degrees on face 0
    other[1, 0, 3] = -1.0  # one corner of six mirrored
    row = bench.tangent_angles(t, other)
    assert row["max_deg"] == pytest.approx(90.0) and row["mean_deg"] == pytest.approx(45.0)
    assert row["sign"] == pytest.approx(1 / 6)


@pytest.mark.parametrize(
    ("extra", "message"),
    [(("--seeds", "2"), "--seeds 2 is too few"), (("--plans", "auto,fast"), "--plans")],
)
def test_bad_options_are_one_sentence(write_scene, tmp_path, monkeypatch, capsys, extra, message):
    path = environment_scene(write_scene)
    assert tiny_cli(monkeypatch, path, tmp_path / "out", tmp_path / "c", *extra) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out" / "bench.csv").exists()


@pytest.mark.skipif(
    bench.TRUTH_MODE not in modes_registry.REGISTRY,
    reason=f"no mode named {bench.TRUTH_MODE} in the registry yet (issue 9)",
)
def test_flat_against_the_truth_is_clearly_biased(tmp_path):
    """On the brick cube flat misses the relief: its bias against the geometry truth
    stays well above its noise at the sweep's largest spp."""
    config = load_config(DATA / "scenes" / "cube.yaml")
    config = bench.bench_config(config, quick=True)
    cache = bench.ReferenceCache(tmp_path / "cache")
    result = bench.run_bench(
        config, ["flat"], ("auto",), cache=cache, spps=[1, 4], flip=False, tangents=False,
        truth_lights=False,
    )  # fmt: skip
    last = result.points[-1]
    assert last["truth_bias"] > 3 * last["bias"] and last["truth_bias"] > 0.5 * last["truth_rmse"]
