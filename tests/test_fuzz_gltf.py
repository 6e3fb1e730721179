"""The glTF generators of tools/fuzz_gltf.py, run through the readers in-process: every
generated file reads, or is refused in one sentence (no other exception, no numpy
warning). The fuzzer runs the same files through the whole CLI; this pass is the fast,
fixed-seed part that pins the readers down."""

from __future__ import annotations

import importlib.util
import random
import sys
import warnings
from pathlib import Path

import pytest

from nmcompare.core.errors import UserError
from nmcompare.io.materials import read_parts, texture_entry
from nmcompare.io.mesh_files import load_mesh_file

REPO = Path(__file__).resolve().parents[1]
SEEDS = range(12)  # per family: about 10 s for all of them


def _module():
    spec = importlib.util.spec_from_file_location("fuzz_gltf", REPO / "tools" / "fuzz_gltf.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


fuzz_gltf = _module()


def test_the_base_asset_is_valid_and_reads(tmp_path):
    _, notes = fuzz_gltf.make("nodes", 0)
    doc, blob, others = fuzz_gltf.base_asset()
    (tmp_path / "normal.png").write_bytes(others["normal.png"])
    path = tmp_path / "asset.glb"
    path.write_bytes(fuzz_gltf._encode(doc, blob, binary=True))
    mesh = load_mesh_file(path, "x", need_tangents=True).mesh
    assert len(mesh.faces) == 16 and len(read_parts(path, "x")) == 1
    assert texture_entry(path, 0, "albedo", "x").blob.startswith(b"\x89PNG")
    assert notes and notes[-1].startswith("layout ")


def test_cases_write_one_asset_per_family(tmp_path):
    found = fuzz_gltf.cases(random.Random(3), tmp_path)
    assert [name.split(":")[1] for name, _ in found] == list(fuzz_gltf.FAMILIES)
    assert all(path.is_file() and path.suffix in (".gltf", ".glb") for _, path in found)
    again = fuzz_gltf.make(*found[0][0].split(":")[1:2], int(found[0][0].split(":")[2]))[0]
    assert again[found[0][1].name] == found[0][1].read_bytes()  # rebuilt from (family, seed)


@pytest.mark.parametrize("family", fuzz_gltf.FAMILIES)
def test_generated_files_read_or_are_refused_in_one_sentence(tmp_path, family):
    for seed in SEEDS:
        files, notes = fuzz_gltf.make(family, seed)
        folder = tmp_path / str(seed)
        folder.mkdir()
        for name, data in files.items():
            (folder / name).write_bytes(data)
        path = folder / fuzz_gltf.asset_name(files)
        reads = (
            (load_mesh_file, (path, "s.yaml: objects[0].mesh")),
            (read_parts, (path, str(path))),
            (texture_entry, (path, 0, "normal", "s.yaml: objects[0].normal_map")),
            (texture_entry, (path, 0, "albedo", "s.yaml: objects[0].albedo")),
        )
        for read, args in reads:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                try:
                    read(*args)
                except UserError as exc:
                    message = str(exc)
                    assert "\n" not in message and len(message) < 2000, (seed, notes, message)
                    assert message.endswith("."), (seed, notes, message)
                    assert "Error:" not in message, (seed, notes, message)  # a raw exception
