"""The files nmcompare ships: the lab's example scenes (`scenes/`), the built-in hard cases
(`scenes/hard/`), their textures (`textures/`, made by res/make_textures.py) and meshes
(`meshes/`, made by res/make_meshes.py). `stress`, `furnace` and `bench` read them here, so
an installed wheel runs them outside a checkout.

A scene argument that is not a file but names one of the packaged scenes (`cube`,
`mirrored`, `hard/degenerate_uv`) reads that scene (`example_scene`).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

ROOT = Path(str(resources.files(__name__)))
SCENES = ROOT / "scenes"
TEXTURES = ROOT / "textures"
MESHES = ROOT / "meshes"


def example_names() -> list[str]:
    """Every packaged scene's name: `cube`, `mirrored`, `hard/<case>`."""
    return sorted(p.relative_to(SCENES).with_suffix("").as_posix() for p in SCENES.rglob("*.yaml"))


def example_scene(name: str) -> Path | None:
    """The packaged scene called `name` (with or without `.yaml`), or None."""
    stem = name.removesuffix(".yaml")
    return SCENES / f"{stem}.yaml" if stem in example_names() else None
