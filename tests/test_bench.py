"""`nmcompare bench`: Monte Carlo sanity, the shared independent reference, noise
subtraction, tables from measured points only, kernel reuse, the reference cache and the
outputs.

Every render here is 32x32 at 1 to 4 spp (references 64 spp).
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from conftest import scene_dict

from nmcompare import modes as modes_registry
from nmcompare.checks import bench, equal_error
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
    """flat under plans auto and full, spp 1 and 4, 8 seeds, against full's reference."""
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
        load_config(path), ["flat"], ("auto", "full"), seeds=8, cache=cache, spps=[1, 4],
        flip=False, tangents=False,
    )  # fmt: skip
    return result


def test_rmse_falls_by_two_per_4x_spp(sanity):
    """RMSE ~ 1/sqrt(spp): per seed, full's RMSE(1 spp) / RMSE(4 spp) = 2 up to noise
    (the reference's own MSE subtracted: without it the ratio is 1.96 in expectation at a
    reference of 16 x 4 spp). The ratio's standard error over the 8 seeds must be small
    enough that the 2 +- 0.3 window is a reliable test, not luck."""
    rmse = {(r["spp"], r["seed"]): r["rmse"] for r in sanity.rows if r["plan"] == "full"}
    ratios = np.array([rmse[(1, k)] / rmse[(4, k)] for k in range(8)])
    se = ratios.std(ddof=1) / math.sqrt(len(ratios))
    assert se < 0.1, se
    assert abs(ratios.mean() - 2.0) < 0.3, (ratios.mean(), se)


def test_bias_of_full_against_its_reference_is_near_zero(sanity):
    """Against an independent render of itself full has no bias: MSE minus the seeds'
    variance and the reference's leaves only estimation noise, a few percent of the MSE
    with 8 seeds over ~1000 pixels, so the estimate stays under 0.4 x RMSE (it would be
    ~RMSE if the variance were not subtracted). The reference resolves full's points."""
    for point in sanity.points:
        if point["plan"] == "full":
            assert point["resolved"] and point["bias"] < 0.4 * point["rmse"], point
    (ref,) = sanity.references
    assert ref["ok"], ref  # it resolves every point of the full series


def test_the_reference_is_full_shared_and_independent(sanity):
    """One reference for the mode: plan full, shared by both plans' series, every point
    measured against it, its spp REF_SPP_FACTOR x the largest swept, and none of its seeds
    used by any sweep point (each point's seeds are distinct from every other point's)."""
    (ref,) = sanity.references
    assert (ref["mode"], ref["plan"]) == ("flat", "full")
    assert ref["shared_by"] == ["flat/auto", "flat/full"]
    assert ref["spp"] == bench.REF_SPP_FACTOR * 4
    assert {p["reference"] for p in sanity.points} == {"flat/full"}
    ref_seeds = set(bench.expand_seeds(ref["seed_ranges"]))
    assert len(ref_seeds) >= bench.REF_MIN_PASSES
    sweep = [bench.expand_seeds(p["seed_ranges"]) for p in sanity.points]
    for seeds in sweep:
        assert not ref_seeds & set(seeds)
    flat = [s for seeds in sweep for s in seeds]
    same_plan = {}
    for p, seeds in zip(sanity.points, sweep, strict=True):
        same_plan.setdefault(p["plan"], []).extend(seeds)
    for seeds in same_plan.values():  # within a series, every render pass has its own seed
        assert len(seeds) == len(set(seeds))
    assert len(flat) == 2 * 8 * (1 + 1)  # 8 seeds, one pass each at 1 and 4 spp, two plans


def test_noise_subtraction_and_the_unresolved_rule_on_known_variance():
    """Images of known noise s against a reference of known noise r (itself the mean of
    16 passes whose spread gives its RMSE, as `run_bench` measures it): the subtracted MSE
    is s^2 (the raw one s^2 + r^2, 25% more here), the reference's RMSE is measured as r,
    and the point is resolved exactly when r <= RESOLVE_SHARE x s."""
    rng = np.random.default_rng(7)
    truth = rng.uniform(0.2, 0.8, (32, 32, 3))
    s, r = 0.1, 0.05
    passes = [truth + rng.normal(0, r * 4, truth.shape) for _ in range(16)]  # mean: noise r
    reference = np.mean(passes, axis=0)
    own = bench.own_rmse(passes)
    assert own == pytest.approx(r, rel=0.03)
    images = [truth + rng.normal(0, s, truth.shape) for _ in range(8)]
    per_seed, point = bench.point_errors(images, reference, own)
    assert point["mse_raw"] == pytest.approx(s**2 + r**2, rel=0.05)
    assert point["mse"] == pytest.approx(s**2, rel=0.05)
    assert point["rmse"] == pytest.approx(s, rel=0.03)
    assert all(e["mse"] == pytest.approx(s**2, rel=0.1) for e in per_seed)
    assert point["bias"] < 0.2 * s and point["resolved"]  # r = 0.5 s: at the share
    for noise, resolved in ((0.04, True), (0.06, False), (0.2, False)):
        _, p = bench.point_errors(images, truth + rng.normal(0, noise, truth.shape), noise)
        assert p["resolved"] is resolved, (noise, p)
    assert not equal_error.is_resolved(0.0, 0.0)  # no error: nothing to resolve
    assert equal_error.noise_subtracted(0.01, 0.02) == 0.0  # never negative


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
    references = 2 + (bench.TRUTH_MODE in modes_registry.REGISTRY)  # + the geometry truth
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
    refs = {(r["mode"], r["plan"]): r for r in data["references"]}
    assert {("flat", "full"), ("tbn", "full")} <= set(refs)  # one full reference per mode
    assert refs[("tbn", "full")]["shared_by"] == ["tbn/auto", "tbn/full"]
    ee = data["tables"]["equal_error"]
    assert ee["targets"] == [4]  # --quick here sweeps 1..4: full's error at its largest
    resolved = {f"{p['mode']}/{p['plan']}" for p in data["points"] if p["resolved"]}
    assert {"flat/full", "tbn/full"} <= set(ee["seconds"]) <= resolved
    assert "equal error: seconds to reach full's own RMSE" in first.out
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


def _points(mode, plan, curve, spps, resolved=None):
    """Synthetic points: seconds = spp x unit, error = curve(seconds)."""
    unit = {"auto": 0.1, "full": 1.0}[plan]
    out = []
    for i, spp in enumerate(spps):
        t = spp * unit
        ok = True if resolved is None else resolved[i]
        out.append({"mode": mode, "plan": plan, "spp": spp, "seconds": t, "rmse": curve(t),
                    "resolved": ok})  # fmt: skip
    return out


def test_no_table_entry_comes_from_outside_measured_points():
    """Pure-noise series, error = c / sqrt(seconds), where the old MSE = bias^2 + c / t model
    would extrapolate a figure for each empty cell. Mode a: auto's last point is
    unresolved (and tiny: used, it would reach every target); mode b: auto is below full's
    error at its first point. Cells outside a series' measured seconds are absent; equal
    error gives bounds, and the speed-ups carry them."""
    spps = [1, 4, 16]
    points = (
        _points("a", "full", lambda t: 0.1 / t**0.5, spps)
        + _points("a", "auto", lambda t: 0.02 / t**0.5, spps, resolved=[True, True, False])
        + _points("b", "full", lambda t: 0.1 / t**0.5, spps)
        + _points("b", "auto", lambda t: 0.001 / t**0.5, spps)
    )
    points[5]["rmse"] = 1e-6  # a/auto at 16 spp: unresolved, must not count
    et = equal_error.equal_time(points, n=5)
    assert et["seconds"][0] == pytest.approx(0.1) and et["seconds"][-1] == pytest.approx(16.0)
    for t, (e, mark) in zip(et["seconds"], et["errors"]["a/full"], strict=True):
        if 1.0 <= t <= 16.0:
            assert (e, mark) == (pytest.approx(0.1 / t**0.5, rel=1e-9), "")  # interpolated
        else:
            assert (e, mark) == (None, "-")  # before its first point
    for t, (e, mark) in zip(et["seconds"], et["errors"]["a/auto"], strict=True):
        if t <= 0.4 * (1 + 1e-9):  # its last resolved point
            assert e == pytest.approx(0.02 / t**0.5, rel=1e-9)
        else:
            assert (e, mark) == (None, "-")  # extrapolation would give 0.02 / sqrt(t)

    ee = equal_error.equal_error(points, spps)
    assert ee["targets"] == [16]  # no 256 or 1024 swept: full's largest spp
    assert ee["target_rmse"] == {"a": [pytest.approx(0.025)], "b": [pytest.approx(0.025)]}
    assert ee["seconds"]["a/full"] == [[pytest.approx(16.0), ""]]  # full reaches its own
    assert ee["seconds"]["a/auto"] == [[pytest.approx(0.4), ">"]]  # not by its last point
    assert ee["seconds"]["b/auto"] == [[pytest.approx(0.1), "<="]]  # below at its first
    assert ee["speedup"]["a/auto"] == [[pytest.approx(40.0), "<"]]
    assert ee["speedup"]["b/auto"] == [[pytest.approx(160.0), ">="]]

    x, y = np.array([1.0, 4.0, 16.0]), np.array([0.1, 0.05, 0.025])
    assert equal_error.seconds_to_reach(x, y, 0.07071067811865475) == (pytest.approx(2.0), "")
    assert equal_error.error_at(x, y, 32.0) == (None, "-")
    assert equal_error.error_at(x, y, 0.5) == (None, "-")
    assert equal_error.target_spps([1, 4, 16, 64, 256, 1024]) == [256, 1024]
    assert equal_error.equal_error(_points("a", "auto", lambda t: t, spps), spps) is None


@pytest.mark.parametrize(
    ("full", "other", "expected"),
    [
        ((4.0, ""), (1.0, ""), (4.0, "")),
        ((4.0, ""), (1.0, "<="), (4.0, ">=")),
        ((4.0, ""), (1.0, ">"), (4.0, "<")),
        ((4.0, "<="), (1.0, ""), (4.0, "<=")),
        ((4.0, ">"), (1.0, ""), (4.0, ">")),
        ((4.0, ">"), (1.0, "<="), (4.0, ">")),
        ((4.0, "<="), (1.0, ">"), (4.0, "<")),
        ((4.0, "<="), (1.0, "<="), (None, "?")),
        ((4.0, ">"), (1.0, ">"), (None, "?")),
        ((None, "-"), (1.0, ""), (None, "?")),
    ],
)
def test_speedup_bounds(full, other, expected):
    """full seconds / other seconds: a bound on either side becomes the bound that follows
    (full at most 4 s, other exactly 1 s: at most 4x); two bounds in one direction say
    nothing."""
    assert equal_error.speedup(full, other) == expected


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
