"""The public Khronos glTF sample models NormalTangentTest and NormalTangentMirrorTest (both
CC-BY 4.0: "Copyright 2017-2018 Analytical Graphics, Inc., CC-BY 4.0 - Mesh and textures by
Ed Mackey"; github.com/KhronosGroup/glTF-Sample-Assets) are right, and deliberately broken
copies of them are not.

No package registry ships them, and fetched files are not committed, so these tests read them
from the folder `NMCOMPARE_SAMPLE_MODELS` names (or ../shared/models beside the checkout), any
depth below it, and are skipped, saying so, where the files are not there. The generated
assets of tests/test_asset.py and tests/test_asset_checks.py hold the same rules everywhere.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from nmcompare.assets.asset import AssetOptions, check_asset

FOLDERS = [os.environ.get("NMCOMPARE_SAMPLE_MODELS", ""), str(REPO.parent / "shared" / "models")]


def sample(name: str) -> Path:
    for folder in filter(None, FOLDERS):
        found = sorted(Path(folder).rglob(f"{name}.glb"))
        if found:
            return found[0]
    pytest.skip(f"{name}.glb is not in NMCOMPARE_SAMPLE_MODELS or ../shared/models")


def glb_parts(path: Path) -> tuple[dict, bytearray]:
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + length])
    binary = bytearray(data[20 + length + 8 :])
    return doc, binary


def write_glb(path: Path, doc: dict, binary: bytes) -> Path:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    binary = bytes(binary) + b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    chunks += struct.pack("<II", len(binary), 0x004E4942) + binary
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks)
    return path


def negate_w(path: Path, out: Path) -> Path:
    """Every TANGENT w of the file times -1 (float accessors, tightly packed or strided)."""
    doc, binary = glb_parts(path)
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            acc = doc["accessors"][prim["attributes"]["TANGENT"]]
            view = doc["bufferViews"][acc["bufferView"]]
            assert acc["componentType"] == 5126
            stride = view.get("byteStride", 16)
            start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
            for i in range(acc["count"]):
                at = start + i * stride + 12
                (w,) = struct.unpack_from("<f", binary, at)
                struct.pack_into("<f", binary, at, -w)
    return write_glb(out, doc, binary)


def without_tangents(path: Path, out: Path) -> Path:
    doc, binary = glb_parts(path)
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            prim["attributes"].pop("TANGENT", None)
    return write_glb(out, doc, binary)


OPTIONS = AssetOptions(views=0)


@pytest.mark.parametrize("name", ["NormalTangentTest", "NormalTangentMirrorTest"])
def test_the_khronos_tangent_tests_are_right(name):
    row, _ = check_asset(sample(name), OPTIONS)
    assert row["verdict"] == "right", row["failed"]
    assert row["coverage"]["triangles_checked"] == 1.0
    tbn = row["renderers"]["tbn"]
    assert tbn["islands_visibly_off"] == 0 and tbn["worst_p99_deg"] < 0.5


def test_negated_w_is_wrong_and_names_handedness(tmp_path):
    path = negate_w(sample("NormalTangentMirrorTest"), tmp_path / "wneg.glb")
    row, _ = check_asset(path, OPTIONS)
    assert row["verdict"] == "wrong"
    assert [f["check"] for f in row["failed"]] == ["handedness"]
    assert row["failed"][0]["figure"] == pytest.approx(100.0)


def test_without_tangent_right_plain_and_wrong_for_mitsuba(tmp_path):
    path = without_tangents(sample("NormalTangentMirrorTest"), tmp_path / "plain.glb")
    row, _ = check_asset(path, OPTIONS)
    assert row["verdict"] == "right", row["failed"]
    assert row["checks"]["handedness"] == "not applicable"
    named, _ = check_asset(path, AssetOptions(views=0, renderers=("mitsuba",)))
    assert named["verdict"] == "wrong" and named["renderers_off"] == ["mitsuba"]
    off = named["renderers"]["mitsuba"]
    assert off["islands_visibly_off"] >= 10 and off["worst_p99_deg"] > 90
    assert np.isfinite(off["worst_p99_deg"])
