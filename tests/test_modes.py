"""The mode registry: one module per mode, read by every command."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import scene_dict

from nmcompare import modes
from nmcompare.checks import validate
from nmcompare.cli import common as cli
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.scene import config
from nmcompare.scene.build import shading_for
from nmcompare.scene.config import load_config
from nmcompare.scene.prepare import prepare_objects

mi = load_mitsuba()


def test_registry_is_what_every_command_reads():
    assert modes.NAMES == ("flat", "no_tangent", "mitsuba", "tbn", "microfacet", "displaced")
    assert config.MODES == modes.NAMES
    assert validate.TANGENT_MODES == ("mitsuba", "tbn", "microfacet")
    for name, mode in modes.REGISTRY.items():
        assert mode.name == name
        assert mode.summary and not mode.summary.endswith(".")
        assert cli.parse_modes(name, Path("x.yaml")) == [name]
    with pytest.raises(UserError, match="unknown mode 'bogus'"):
        cli.parse_modes("flat,bogus", Path("x.yaml"))


def test_one_module_per_mode():
    package = Path(modes.__file__).parent
    shared = {"__init__", "base", "texture", "perturbed", "material"}  # what every mode builds on
    modules = {p.stem for p in package.glob("*.py")} - shared
    assert modules == set(modes.NAMES)


@pytest.mark.parametrize("name", modes.NAMES)
def test_without_a_normal_map_every_mode_is_flat(write_scene, name):
    scene = scene_dict(objects=[{"mesh": "cube", "albedo": [0.5, 0.5, 0.5]}], modes=[name])
    cfg = load_config(write_scene(scene))
    (obj,) = prepare_objects(cfg)
    assert obj.normal_map is None
    bsdf = shading_for(mi, cfg, obj, name).bsdf
    assert "Diffuse" in str(bsdf).split("[")[0], str(bsdf)


@pytest.mark.parametrize("name", ["no_tangent", "mitsuba", "tbn"])
def test_with_a_normal_map_the_mode_perturbs(write_scene, name):
    scene = scene_dict(modes=[name])
    scene["objects"][0]["normal_map"] = [0.7, 0.5, 0.9]
    cfg = load_config(write_scene(scene))
    (obj,) = prepare_objects(cfg)
    assert not np.allclose(obj.normal_map, [0.5, 0.5, 1.0])
    bsdf = shading_for(mi, cfg, obj, name).bsdf
    assert "Diffuse" not in str(bsdf).split("[")[0], str(bsdf)
