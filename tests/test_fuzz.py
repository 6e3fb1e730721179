"""The fuzzer's short fixed-seed pass (tools/fuzz.py): every case ends in exit 0 or a clean error.

The long run is `python tools/fuzz.py --minutes 15`; this pass runs a fixed set of cases
(seed 0) so a failure here is reproducible with the same command. The oracle itself is
tested on hand-made outcomes first, so a fuzzer that sees nothing cannot pass silently.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CASES, SEED = 400, 0  # about 50 s on 2 idle cores

# Classes the long run found (tools/fuzz.py --minutes 15 --seed 20261212) before the fixes of
# issue 7 sections 1-6 were merged: substring of the class key -> where it belongs ("NEW":
# not in the issue). The failure message labels each class found; every one still fails.
KNOWN = {
    "RecursionError @ config.py": "issue 7 s3: excessive nesting in the scene file",
    "RuntimeError @ render.py:render": "issue 7 s1/s3: spp above what Mitsuba supports",
    "RuntimeError @ scene.py:build_scene": "issue 7 s3: spp >= 2^63 reaches Mitsuba as a float",
    "OverflowError @ config.py": "issue 7 s3: origin/target 1e308 overflows the clip planes",
    "OverflowError @ mesh_files.py:_view_elements": "issue 7 s7: glTF count/byteLength Inf",
    "OverflowError @ mesh_files.py:_buffers": "NEW (sibling of s7): glTF buffers.byteLength Inf",
    "OverflowError @ mesh_files.py:<listcomp>": "NEW: PLY number token inf/1e999 in _read_ply",
    "@ textures.py:_is_16_bit_colour_png": "issue 7 s3: PNG truncated to ~20 bytes",
    "ValueError @ textures.py:_read_png_16": "NEW: 16-bit PNG whose IHDR size disagrees",
    "ValueError @ textures.py:read_image": "NEW: Pillow's ValueError (truncated IHDR) uncaught",
    "@ tangents.py:_check_finite": "issue 7 s7: transform.scale -1e308 / 1e-320",
    "RuntimeError @ scene.py:shading_for": "NEW: albedo [r, g, b] > 1 passes config.py",
    "NaN/Inf in render EXR": "NEW (s7): OBJ UV 1e308 overflows float32 (scene.py)",
    "error line over 2000 characters": "issue 7 s3: quoted values not cut to a readable length",
    "a message of the OpenEXR C library": "NEW: textures._read_exr lets OpenEXR print",
    "hidden output file written": "issue 7 s3: name '.' or '..' writes hidden files",
    "timeout @ render.py:render": "large but valid work (spp 1048577 at 16x16), 60 s limit",
    # Found by the hostile generators (tools/fuzz_hostile.py, seed 12, 700 cases) and fixed:
    "NotImplementedError @ reference_cache.py": "a cache .npz of an unknown zip compression",
    "interrupted run changed the output folder": "report's page committed, then 'left as it was'",
}


def _fuzz_module():
    spec = importlib.util.spec_from_file_location("nmcompare_fuzz", REPO / "tools" / "fuzz.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


fuzz = _fuzz_module()


def _case_folder(tmp_path: Path) -> Path:
    fuzz.write_case_dir(tmp_path / "case", {"scene.yaml": b"name: fz\n"})
    return tmp_path / "case"


def test_oracle_flags_a_left_temporary_file(tmp_path):
    folder = _case_folder(tmp_path)
    before = fuzz._tree_hashes(folder)
    (folder / "out" / ".fz.abc.exr.tmp").write_bytes(b"x")
    symptoms = [s for s, _ in fuzz._check(folder, before, 0, "", "render")]
    assert "temp-left" in symptoms


def test_oracle_accepts_one_error_line_and_rejects_two(tmp_path):
    folder = _case_folder(tmp_path)
    before = fuzz._tree_hashes(folder)
    clean = "fz: scene.yaml\nnmcompare: error: scene.yaml: camera.width: use 1..16384.\n"
    assert fuzz._check(folder, before, 2, clean, "render") == []
    noisy = clean + "scene.yaml: (EXR_ERR_CORRUPT_CHUNK) Decode pipeline unable\n"
    assert [s for s, _ in fuzz._check(folder, before, 2, noisy, "render")] == ["error-format"]
    assert [s for s, _ in fuzz._check(folder, before, 1, "", "render")] == ["exit-code"]


def test_oracle_flags_a_failed_run_that_changed_the_output_folder(tmp_path):
    folder = _case_folder(tmp_path)
    before = fuzz._tree_hashes(folder)
    (folder / "out" / "fz.exr").write_bytes(b"new exr")  # the PNG stays the old one
    error = "nmcompare: error: out/fz.png: cannot be replaced.\n"
    assert "mixed-output" in [s for s, _ in fuzz._check(folder, before, 2, error, "render")]
    assert "partial-set" in [s for s, _ in fuzz._check(folder, before, 0, "", "render")]


def test_oracle_holds_a_signal_to_its_sentence_and_its_folder(tmp_path):
    folder = _case_folder(tmp_path)
    before = fuzz._tree_hashes(folder)
    spec = {"how": "hook", "point": "committed", "name": "SIGTERM"}
    left = "nmcompare: interrupted; out was left as it was.\n"
    assert fuzz._check(folder, before, 143, left, "render", [], spec) == []
    assert [s for s, _ in fuzz._check(folder, before, 143, "", "render", [], spec)] == [
        "signal-message"
    ]
    assert [s for s, _ in fuzz._check(folder, before, 143, left, "render", [], None)] == [
        "exit-code"  # no signal was sent: 143 is not an outcome
    ]
    (folder / "out" / "fz.exr").write_bytes(b"new exr")
    found = [s for s, _ in fuzz._check(folder, before, 143, left, "render", [], spec)]
    assert found == ["mixed-output"]


def test_oracle_flags_what_a_killed_run_left_after_a_successful_one(tmp_path):
    files = {"scene.yaml": b"name: fz\n", "out/.nmcompare.lock": b"4194303\n"}
    fuzz.write_case_dir(tmp_path / "case", files)
    folder = tmp_path / "case"
    before = fuzz._tree_hashes(folder)
    argv = ["render", "scene.yaml", "--out", "out"]
    assert [s for s, _ in fuzz._check(folder, before, 0, "", "render", argv)] == ["stale-left"]
    (folder / "out" / ".nmcompare.lock").unlink()  # cleaned, as it should be, on exit 0
    assert fuzz._check(folder, before, 0, "", "render", argv) == []
    assert fuzz._check(folder, before, 2, "nmcompare: error: x.\n", "render", argv) == []


def test_oracle_flags_a_raw_angle_bracket_in_the_page_data(tmp_path):
    folder = _case_folder(tmp_path)
    before = fuzz._tree_hashes(folder)
    page = '<script type="application/json" id="nm-data">[{"key":"%s"}]</script>'
    (folder / "out" / "index.html").write_text(page % "\\u003c!--")
    assert fuzz._check(folder, before, 0, "", "report", ["report", "out"]) == []
    (folder / "out" / "index.html").write_text(page % "<!--")
    assert [s for s, _ in fuzz._check(folder, before, 0, "", "report", ["report", "out"])] == [
        "page"
    ]


def test_the_hostile_seeds_are_valid_and_every_kind_is_drawn(tmp_path):
    """The report outputs build a page (exit 0), the cache entry is a hit, placements
    become what they name on disk, and seed 0 draws every kind: a generator that never
    reaches nmcompare's checks cannot pass for one that found nothing."""
    seeds = fuzz.make_seeds()
    report = {"id": 0, "command": "report", "outputs": list(fuzz.hostile.REPORT_FILES),
              "mutations": []}  # fmt: skip
    files, argv, _ = fuzz.build_case(report, seeds)
    fuzz.write_case_dir(tmp_path / "r", files)
    verdict = fuzz.run_one(tmp_path / "r", argv, "report", report)
    assert verdict["code"] == 0 and "key" not in verdict, verdict
    html = (tmp_path / "r" / "out" / "index.html").read_text()
    for section in ("render-fz", "validate-fz", "bench", "stress", "furnace", "assets"):
        assert f'id="{section}"' in html, section

    cache = {"id": 1, "command": "cache", "mutations": [], "cache_mutations": []}
    files, _, _ = fuzz.build_case(cache, seeds)
    fuzz.write_case_dir(tmp_path / "c", files)
    from nmcompare.checks.reference_cache import ReferenceCache

    found = ReferenceCache(tmp_path / "c" / "cache").get(
        fuzz.hostile.CACHE_KEY, 16, fuzz.hostile.PARTS, fuzz.hostile.SHAPE
    )
    assert isinstance(found, tuple), found

    special = {"a": fuzz.Special("fifo"), "b": fuzz.Special("loop"), "c": fuzz.Special("folder"),
               "d": fuzz.Special("link:/dev/zero"), "scene.yaml": b"x"}  # fmt: skip
    fuzz.write_case_dir(tmp_path / "s", special)
    import stat

    assert stat.S_ISFIFO(os.lstat(tmp_path / "s" / "a").st_mode)
    assert os.readlink(tmp_path / "s" / "b") == "b" and (tmp_path / "s" / "c").is_dir()
    assert os.readlink(tmp_path / "s" / "d") == "/dev/zero"

    rng = fuzz.random.Random(SEED)
    drawn = [fuzz.draw_case(rng, i) for i in range(CASES)]
    kinds = {c["command"] for c in drawn}
    assert {"render", "validate", "report", "cache"} <= kinds
    assert sum(c.get("placement") is not None for c in drawn) > 20
    assert sum(bool(c.get("signal")) for c in drawn) > 20
    assert {c["gltf"][0] for c in drawn if c.get("gltf")} == set(fuzz.gltf_cases.FAMILIES)


def test_a_case_is_rebuilt_byte_for_byte_from_its_description():
    seeds = fuzz.make_seeds()
    rng = fuzz.random.Random(7)
    for index in range(300):  # every kind: scene, glTF, report, cache, placements, signals
        case = fuzz.draw_case(rng, index)
        assert fuzz.build_case(case, seeds) == fuzz.build_case(case, seeds)


def _label(key: str) -> str:
    for pattern, where in KNOWN.items():
        if pattern in key:
            return where
    return "not seen before: add it here once understood"


def test_fixed_seed_pass_finds_no_failure(tmp_path):
    args = argparse.Namespace(
        minutes=10.0, cases=CASES, seed=SEED, jobs=1, timeout=60.0, memory_gib=4.0,
        out=tmp_path / "repro", json=None, no_shrink=True, verbose=False,
    )  # fmt: skip
    args.out.mkdir()
    result = fuzz.fuzz(args)
    assert result["counts"]["cases"] == CASES
    found = [
        f"{entry['count']:>4} x {key} [{_label(key)}]: {'; '.join(entry['notes'])}"
        for key, entry in sorted(result["classes"].items())
    ]
    assert not found, (
        f"the fuzzer (seed {SEED}, {CASES} cases; rerun: python tools/fuzz.py --seed {SEED} "
        f"--cases {CASES} --out DIR) found {len(found)} failure class(es):\n" + "\n".join(found)
    )
