"""The pictures `validate model.glb --out OUT` writes beside its JSON, staged with it as one
output set (`nmcompare.io.outputs`), for the report page and for a person browsing OUT.

    <name>.views.exr          per picture view: each mode's radiance (`view<k>.<mode>.R/G/B`)
                              and its angle to the raster reference (`view<k>.<mode>.angle.Y`,
                              degrees), float32; `view<k>.compared.Y` is 1 where a pixel was
                              compared, 0 where not (the angle is 0 there: no NaN in an EXR)
    <name>.thumb.png          the first view in the last mode (the library's thumbnail), or,
                              without views, the first UV picture
    <name>.uv<m>.<layer>.png  UV layout m with each island filled by its status, one layer
                              per check and `all` (`nmcompare.assets.uv_maps`)
    <name>.uv<m>.normal.png   layout m's normal map with the failing islands outlined

What was written is listed in the JSON (`pictures`), which the page reads: files an earlier
run left behind are never shown as this run's.

Views. The first `PICTURE_VIEWS` views of the rig (`framing.view_directions`: diagonals in
antipodal pairs, so 4 views see a model from all round) are rendered at the views' own size
(`--size`) with `PICTURE_SPP` samples per pixel, in the same Mitsuba scene the screen-space
comparison traced (`JobScene`, the meshes and BVH built once), through the mode's own
integrator. Images stay float32 until they are encoded (EXR float32; PNG 8-bit sRGB).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import numpy as np
from PIL import Image

from nmcompare.assets import uv_maps
from nmcompare.checks.asset import CHECKS
from nmcompare.core.backend import load_mitsuba
from nmcompare.io import exr
from nmcompare.io.preview import tonemap
from nmcompare.rendering.renderer import render_passes
from nmcompare.scene.build import sensor_dict

PICTURE_VIEWS = 4
"""Views rendered as pictures (the rest of `--views` only feed the angle statistics)."""
PICTURE_SPP = 32
"""Samples per pixel of a picture view (benchmarks/bench_asset_views.py measures the cost)."""
THUMB_MAX = 256
"""Longest side of the thumbnail, in pixels (box-filtered by an integer factor)."""
HEAT_MAX_DEG = 10.0
"""The page's angle colour scale runs from 0 to this, clipped above (as validate's PNGs)."""


class Pictures:
    """The pictures of one asset, drawn while it is validated (`check_asset`), staged with
    its JSON by `validate_and_write`. `files` maps each file name to its writer."""

    def __init__(self, name: str, views: int = PICTURE_VIEWS, spp: int = PICTURE_SPP):
        self.name, self.views, self.spp = name, views, spp
        self.files: dict[str, Callable[[str], None]] = {}
        self.manifest: dict = {"views": None, "maps": [], "maps_not_drawn": [],
                               "thumbnail": None, "seconds": {}}  # fmt: skip
        self._rendered: list[dict] = []
        self._first_map: np.ndarray | None = None
        self.header: dict = {}  # provenance for the EXR header, set by the caller

    # ------------------------------------------------------------------ files
    def add_png(self, file: str, pixels: np.ndarray) -> str:
        def write(temp: str) -> None:
            Image.fromarray(pixels).save(temp, format="PNG", compress_level=6)

        self.files[file] = write
        return file

    # ------------------------------------------------------------------ UV pictures
    def add_maps(self, parts, results) -> None:
        """The UV pictures of every part (`parts`: CheckParts, `results`: per part its
        CheckResults), drawn now so that the parts' maps can be freed afterwards."""
        start = time.perf_counter()
        drawn, left = uv_maps.draw_layouts(parts, results)
        for m, layout in enumerate(drawn):
            entry = {
                "index": m,
                "map": layout.map_name,
                "map_size": list(layout.map_size) if layout.map_size else None,
                "size": [layout.width, layout.height],
                "factor": layout.factor,
                "zoom": layout.zoom,
                "parts": [part.label for _, part, _ in layout.parts],
                "skipped": layout.skipped,
                "layers": {},
                "normal": None,
                "failing": layout.failing,
            }
            if layout.skipped is None:
                for name in [uv_maps.OVERALL, *CHECKS]:
                    pixels = uv_maps.encode(layout.layers[name], layout.labels[name])
                    file = self.add_png(f"{self.name}.uv{m}.{name}.png", pixels)
                    entry["layers"][name] = {
                        "file": file,
                        "texels": layout.statuses[name],
                        "unlabelled": layout.unlabelled[name],
                    }
                    if self._first_map is None:
                        self._first_map = layout.layers[name]
                if layout.normal is not None:
                    pixels = uv_maps.encode(layout.normal, layout.labels["normal"])
                    entry["normal"] = self.add_png(f"{self.name}.uv{m}.normal.png", pixels)
                    self._first_map = layout.normal if m == 0 else self._first_map
            self.manifest["maps"].append(entry)
        self.manifest["maps_not_drawn"] = [
            {"map": layout.map_name, "parts": [part.label for _, part, _ in layout.parts]}
            for layout in left
        ]
        self.manifest["seconds"]["maps"] = time.perf_counter() - start

    # ------------------------------------------------------------------ views
    def wants_view(self, index: int) -> bool:
        return index < self.views

    def add_view(self, index, direction, config, cache: dict, modes, report) -> None:
        """Render view `index` (its camera is `config`'s) in every mode, in the scene the
        comparison built (`cache`, see `validate.validate`), and keep its angle images."""
        start = time.perf_counter()
        mi = load_mitsuba(config.scene.render.variant)
        job = cache["mitsuba"]["job"]
        sampler = {"type": "independent", "sample_count": self.spp}
        sensor = mi.load_dict(sensor_dict(mi, config, sampler))
        seed = config.scene.render.seed
        view = {"view": list(direction), "radiance": {}, "angle": {}, "seconds": {},
                "compared": report.compared.astype(np.float32)}  # fmt: skip
        for mode in modes:
            clock = time.perf_counter()
            job.use(mode)
            integrator = job.integrator(mode)
            image = render_passes(mi, job.scene, self.spp, seed, integrator=integrator,
                                  sensor=sensor)  # fmt: skip
            view["radiance"][mode] = np.ascontiguousarray(image[..., :3], np.float32)
            angle = np.where(report.compared, report.angle_images[mode], 0.0)
            view["angle"][mode] = angle.astype(np.float32)
            view["seconds"][mode] = time.perf_counter() - clock
        self._rendered.append(view)
        seconds = self.manifest["seconds"]
        seconds["views"] = seconds.get("views", 0.0) + time.perf_counter() - start

    def finish(self, modes) -> None:
        """Stage the views' EXR and the thumbnail (after `add_maps` and `add_view`)."""
        if self._rendered:
            channels = {}
            listed = []
            for k, view in enumerate(self._rendered):
                for mode in modes:
                    for c, values in zip("RGB", np.moveaxis(view["radiance"][mode], -1, 0),
                                         strict=True):  # fmt: skip
                        channels[f"view{k}.{mode}.{c}"] = values
                    channels[f"view{k}.{mode}.angle.Y"] = view["angle"][mode]
                channels[f"view{k}.compared.Y"] = view["compared"]
                listed.append(
                    {
                        "view": view["view"],
                        "seconds": {m: float(s) for m, s in view["seconds"].items()},
                    }
                )
            h, w = self._rendered[0]["radiance"][modes[0]].shape[:2]
            file = f"{self.name}.views.exr"
            meta = {
                "views": json.dumps(listed),
                "modes": ",".join(modes),
                "spp": int(self.spp),
                "heat_max_deg": float(HEAT_MAX_DEG),
                "angles": "degrees between each mode's mapped normal and the raster "
                "reference's; 0 where no pixel was compared (view<k>.compared.Y is 0 there)",
                **self.header,
            }
            self.files[file] = lambda temp: exr.save(temp, channels, meta)
            self.manifest["views"] = {
                "file": file,
                "modes": list(modes),
                "spp": int(self.spp),
                "size": [int(w), int(h)],
                "heat_max_deg": HEAT_MAX_DEG,
                "views": listed,
            }
            thumb = tonemap(shrunk(self._rendered[0]["radiance"][modes[-1]]))
            self.manifest["thumbnail"] = self.add_png(f"{self.name}.thumb.png", thumb)
        elif self._first_map is not None:  # sRGB already: encoded as it is
            pixels = uv_maps.encode(shrunk(self._first_map))
            self.manifest["thumbnail"] = self.add_png(f"{self.name}.thumb.png", pixels)


def shrunk(image: np.ndarray) -> np.ndarray:
    """`image` box-filtered by the smallest integer factor that fits it in `THUMB_MAX`."""
    factor = max(1, -(-max(image.shape[:2]) // THUMB_MAX))
    return uv_maps.box_filter(image, factor)


def stage(pictures: Pictures, outs) -> None:
    """Stage every picture in the output set `outs` (an `OutputSet`)."""
    for file, write in pictures.files.items():
        outs.stage(file, write)
