"""Multi-layer OpenEXR files: one channel per layer component, metadata in the header.

Layer naming follows the EXR convention `<layer>.<channel>`: `tbn.R`, `tbn.G`, `tbn.B`
for radiance and `tbn.normal.X/Y/Z` for the first-hit shading normal, so viewers such
as tev or Nuke list each mode as a layer. Header attributes are prefixed `nmcompare.`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR

from .outputs import atomic_write

HEADER_PREFIX = "nmcompare."


def write_layers(path: str | Path, channels: dict[str, np.ndarray], metadata: dict) -> Path:
    """Write (H, W) float32 / uint32 channels and metadata (str, int, float) atomically."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in metadata.items():
        header[HEADER_PREFIX + key] = value
    data = {}
    for name, values in channels.items():
        values = np.ascontiguousarray(values)
        if values.dtype not in (np.float32, np.uint32, np.float16):
            values = values.astype(np.float32)
        data[name] = values

    def write(temp: str) -> None:
        with OpenEXR.File(header, data) as file:
            file.write(temp)

    return atomic_write(path, write)


def read_layers(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Channels (by full name) and the nmcompare metadata of a file written above."""
    with OpenEXR.File(str(path), separate_channels=True) as file:
        part = file.parts[0]
        channels = {name: np.array(ch.pixels) for name, ch in part.channels.items()}
        metadata = {
            key[len(HEADER_PREFIX) :]: value
            for key, value in part.header.items()
            if key.startswith(HEADER_PREFIX)
        }
    return channels, metadata


def stack(channels: dict[str, np.ndarray], layer: str, names: str) -> np.ndarray:
    """(H, W, len(names)) array of `layer.<c>` for each c, e.g. stack(ch, 'tbn', 'RGB')."""
    prefix = f"{layer}." if layer else ""
    return np.stack([channels[prefix + c] for c in names], axis=-1)


def render_channels(result) -> dict[str, np.ndarray]:
    """The EXR layers of a RenderResult: per mode radiance and normal, then the shared hit."""
    out: dict[str, np.ndarray] = {}
    for mode, image in result.modes.items():
        for i, c in enumerate("RGB"):
            out[f"{mode}.{c}"] = image.radiance[..., i]
        for i, c in enumerate("XYZ"):
            out[f"{mode}.normal.{c}"] = image.normal[..., i]
    hit = result.first_hit
    for i, c in enumerate("XYZ"):
        out[f"position.{c}"] = hit.position[..., i]
    out["uv.U"], out["uv.V"] = hit.uv[..., 0], hit.uv[..., 1]
    out["object_id"] = (hit.object_id + 1).astype(np.uint32)  # 0 = background
    out["prim_id"] = (hit.prim_id + 1).astype(np.uint32)  # 0 = background
    return out


def render_metadata(result) -> dict:
    meta = {
        "spp": int(result.spp),
        "seed": int(result.seed),
        "max_depth": int(result.max_depth),
        "variant": result.variant,
        "modes": ",".join(result.modes),
        "plan": str(getattr(result, "plan", None)),
        "config": result.config.text,
        "config_path": str(result.config.path),
        "conventions": "uv origin bottom-left (OpenGL); normal maps OpenGL green; "
        "B = w * cross(N, T); object_id/prim_id are index + 1, 0 = background",
    }
    for mode, image in result.modes.items():
        meta[f"seconds.{mode}"] = float(image.seconds)
    for name, version in result.versions.items():
        meta[f"version.{name}"] = version
    return meta
