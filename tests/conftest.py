"""Shared helpers: small scene files written into a temporary folder."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from nmcompare.data import ROOT as DATA

REPO = Path(__file__).resolve().parents[1]
TEXTURES = DATA / "textures"


def scene_dict(**overrides) -> dict:
    """A small, noise-free-friendly cube scene; keyword arguments replace top-level keys."""
    scene = {
        "name": "test",
        "camera": {
            "origin": [3.0, 2.5, 4.0],
            "target": [0.0, 0.0, 0.0],
            "up": [0.0, 1.0, 0.0],
            "fov": 40,
            "width": 64,
            "height": 64,
        },
        "render": {"spp": 4, "seed": 0, "max_depth": "auto"},
        "objects": [{"mesh": "cube", "albedo": [0.5, 0.5, 0.5], "normal_map": [0.5, 0.5, 1.0]}],
        "lights": [{"type": "directional", "direction": [-1.0, -1.0, -0.5]}],
        "modes": ["flat", "no_tangent", "mitsuba", "tbn"],
    }
    scene.update(overrides)
    return scene


@pytest.fixture
def write_scene(tmp_path):
    """write_scene(dict_or_text, name='scene.yaml') -> path of a YAML file in tmp_path."""

    def write(content, name: str = "scene.yaml") -> Path:
        path = tmp_path / name
        text = content if isinstance(content, str) else yaml.safe_dump(content, sort_keys=False)
        path.write_text(text)
        return path

    return write


CHROMIUM = Path("/usr/bin/chromium")
"""Debian's Chromium, which the page tests drive through Playwright (.ci/run installs it)."""
NO_CHROMIUM = "no /usr/bin/chromium (.ci/run installs Debian's chromium)"


@pytest.fixture(scope="module")
def browser():
    """One Chromium for a test module."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM))
        yield chromium
        chromium.close()
