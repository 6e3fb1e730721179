"""Multi-layer OpenEXR files: one channel per layer component, metadata in the header.

Layer naming follows the EXR convention `<layer>.<channel>`: `tbn.R`, `tbn.G`, `tbn.B`
for radiance and `tbn.normal.X/Y/Z` for the first-hit shading normal, so viewers such
as tev or Nuke list each mode as a layer. Header attributes are prefixed `nmcompare.`.

Header attributes of a `render` EXR (`render_metadata`):

- `spp`, `seed`, `max_depth` (int), `variant` (str): the render settings used;
- `modes` (str): the modes, comma-separated, in layer order;
- `config` (str): the scene YAML's text as read;
- `config_path` (str): the YAML's path relative to the output folder (`../scenes/cube.yaml`),
  or only its file name when the two share no folder but the root: never an absolute path,
  so a file passed on does not reveal user names or folder layouts;
- `conventions` (str): UV origin, green channel, handedness, id encoding;
- `seconds.<mode>` (float): render time of each mode;
- `version.<package>` (str): versions of nmcompare, mitsuba, drjit, numpy, OpenEXR and
  trimesh.

- `machine` (str, JSON): system, CPU, cores, Dr.Jit threads, Python (`provenance`): what
  the seconds came from, with no host or user names.

A `validate` EXR (`report.validation_layers`) holds `tolerance_deg` (float), `report`
(str: the `--json` report) and `angles` (str: what the angle layers mean), plus
`config_path`, `version.<package>` and `machine` as above (`provenance`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import OpenEXR

from nmcompare.core.provenance import machine, package_versions
from nmcompare.io.outputs import atomic_write

HEADER_PREFIX = "nmcompare."


def write_layers(path: str | Path, channels: dict[str, np.ndarray], metadata: dict) -> Path:
    """`save` to a temporary file, then rename it onto `path`."""
    return atomic_write(path, lambda temp: save(temp, channels, metadata))


def save(path: str | Path, channels: dict[str, np.ndarray], metadata: dict) -> None:
    """Write (H, W) float32 / uint32 channels and metadata (str, int, float) to `path`."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in metadata.items():
        header[HEADER_PREFIX + key] = value
    data = {}
    for name, values in channels.items():
        values = np.ascontiguousarray(values)
        if values.dtype not in (np.float32, np.uint32, np.float16):
            values = values.astype(np.float32)
        data[name] = values

    with OpenEXR.File(header, data) as file:
        file.write(str(path))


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


def relative_config_path(config_path: str | Path, out_dir: str | Path) -> str:
    """The YAML's path as seen from the output folder, never absolute (see the docstring)."""
    config_path, out_dir = Path(config_path).resolve(), Path(out_dir).resolve()
    if os.path.commonpath([config_path, out_dir]) == config_path.anchor:
        return config_path.name
    return os.path.relpath(config_path, out_dir)


def render_metadata(result, out_dir: str | Path) -> dict:
    """The header of a render EXR written into `out_dir`."""
    meta = {
        "spp": int(result.spp),
        "seed": int(result.seed),
        "max_depth": int(result.max_depth),
        "variant": result.variant,
        "modes": ",".join(result.modes),
        "plan": str(getattr(result, "plan", None)),
        "config": result.config.text,
        "config_path": relative_config_path(result.config.path, out_dir),
        "conventions": "uv origin bottom-left (OpenGL); normal maps OpenGL green; "
        "B = w * cross(N, T); object_id/prim_id are index + 1, 0 = background",
    }
    for mode, image in result.modes.items():
        meta[f"seconds.{mode}"] = float(image.seconds)
    for name, version in result.versions.items():
        meta[f"version.{name}"] = version
    meta["machine"] = machine_json()
    return meta


def machine_json() -> str:
    return json.dumps(machine(), sort_keys=True)


def provenance(config_path: str | Path, out_dir: str | Path) -> dict:
    """Where a result came from, for outputs other than a render's (which has its own)."""
    meta = {"config_path": relative_config_path(config_path, out_dir), "machine": machine_json()}
    for name, version in package_versions().items():
        meta[f"version.{name}"] = version
    return meta
