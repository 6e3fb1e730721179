"""Each normal-mapping mode against the relief it stands for, one light at a time.

For every visible face of a lone box (the lab's cube) and every elevation in
`ELEVATIONS`, one directional light of irradiance 1 meets that face at that angle from
its normal, coming from the camera's side (its azimuth is the camera's, projected on the
face). Each mode in `MODES` is rendered under `--plan auto`, the relief (`TRUTH_MODE`,
the `displaced` mode) under `--plan full`, and over the face's interior pixels (3x3
erosion, `furnace.interior`) this reports

- **RMSE** of the mode against the relief (mean of RGB; `relative_rmse`: over the
  relief's mean), and the relief's own noise (from two seeds: it is in every RMSE);
- **mean / relief**: the ratio of the face's mean radiance, with the standard error the
  relief's noise gives it (the modes' images under the convex plan are noise-free but
  for the pixel footprint).

`nmcompare bench` adds this table to its output (`BenchResult.truth_lights`) where it
measures the truth; `markdown` writes it for the README.
"""

from __future__ import annotations

import math

import numpy as np

from nmcompare import modes as modes_registry
from nmcompare.checks.furnace import face_labels, interior
from nmcompare.core.backend import load_mitsuba
from nmcompare.io.outputs import deferred_signals
from nmcompare.rendering.plan import make_plan
from nmcompare.rendering.renderer import mode_normals, render_passes
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import DirectionalLight

ELEVATIONS = (0.0, 60.0, 80.0)  # degrees from the face's normal
MODES = ("flat", "mitsuba", "tbn", "microfacet")
TRUTH_MODE = "displaced"
SPP = {True: 64, False: 256}  # --quick: the relief's spp (two seeds of half each); modes: the same
MIN_PIXELS = 50  # a face with fewer interior pixels is not reported
LIGHT_KEY = "to_world"  # a directional emitter travels along to_world's +z


def _up(d):
    """Any vector not parallel to d (look_at's up)."""
    return [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0]


def skip_reason(config, objects) -> str | None:
    """Why the comparison does not apply to this scene (None: it does)."""
    if TRUTH_MODE not in modes_registry.REGISTRY:
        return f"no mode named {TRUTH_MODE} in the registry"
    if len(objects) != 1 or config.scene.objects[0].mesh != "cube":
        return "one light per face needs a lone built-in cube (planar faces)"
    if objects[0].normal_map is None:
        return "the cube has no normal map: there is no relief to be true to"
    return None


def light_direction(normal, toward_camera, elevation_deg: float) -> np.ndarray:
    """The direction a directional light travels to meet a face of `normal` at
    `elevation_deg` from it, coming from the side of `toward_camera` (a vector from the
    face toward the camera)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.asarray(toward_camera, float)
    a = a - n * (n @ a)
    if np.linalg.norm(a) < 1e-9:  # the camera looks along the normal: any tangent
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    t = math.radians(elevation_deg)
    return -(math.cos(t) * n + math.sin(t) * a)


def _faces(config, objects):
    """{label: (interior mask, mean geometric normal, mean position)} of the visible faces."""

    hit, _ = mode_normals(config, objects, [])
    labels = face_labels(hit.geo_normal, hit.valid)
    keep = interior(labels)
    out = {}
    for face in sorted(set(labels[keep].ravel()) - {""}):
        mask = keep & (labels == face)
        if mask.sum() >= MIN_PIXELS:
            normal = hit.geo_normal[mask].mean(0)
            out[face] = (mask, normal / np.linalg.norm(normal), hit.position[mask].mean(0))
    return out


def compare(config, objects, quick: bool, modes=MODES, elevations=ELEVATIONS, log=None) -> dict:
    """The comparison (module docstring) as a JSON-ready dict; {"skipped": reason} where
    it does not apply."""

    why = skip_reason(config, objects)
    if why is not None:
        return {"skipped": why}
    mi = load_mitsuba(config.scene.render.variant)
    spp = SPP[bool(quick)]
    camera = np.asarray(config.scene.camera.origin, float)
    faces = _faces(config, objects)
    if not faces:  # a small image: an IndexError below before (bench at 16x16)
        return {
            "skipped": f"no face of the cube covers {MIN_PIXELS} interior pixels at "
            f"{config.scene.camera.width}x{config.scene.camera.height}"
        }
    setups = [
        (elevation, face, light_direction(normal, camera - centre, elevation))
        for elevation in elevations
        for face, (_, normal, centre) in faces.items()
    ]
    # One scene per mode, built with the first light; each setup turns that light.
    first = DirectionalLight(type="directional", direction=tuple(float(x) for x in setups[0][2]))
    scene_cfg = config.scene.model_copy(update={"lights": [first]})
    cfg = type(config)(scene_cfg, config.path, config.text, list(config.notes))
    key = f"light_0_directional.{LIGHT_KEY}"

    def images(mode, plan_name, seeds):
        """{setup index: [one image per seed]} of a mode under every setup's light."""
        plan = make_plan(cfg, objects, [mode], plan_name, command="bench")
        assert plan.lights == (0,), plan.dropped  # every setup lights a visible face
        with deferred_signals():  # Mitsuba builds Python plugins (renderer.first_hit)
            scene, _ = build_scene(mi, cfg, objects, mode, plan=plan)
        params = mi.traverse(scene)
        out = {}
        for i, (_, _, d) in enumerate(setups):
            params[key] = mi.ScalarTransform4f().look_at(
                origin=[0.0, 0.0, 0.0], target=[float(x) for x in d], up=_up(d)
            )
            params.update()
            out[i] = [render_passes(mi, scene, spp // len(seeds), s)[..., :3] for s in seeds]
        if log is not None:
            log(f"truth lights: {mode} under {len(setups)} lights done")
        return out

    truth = images(TRUTH_MODE, "full", [1, 2])
    rendered = {mode: images(mode, "auto", [3]) for mode in modes}
    rows, noise = [], {}
    for i, (elevation, face, _) in enumerate(setups):
        mask = faces[face][0]
        a, b = (im.astype(np.float64).mean(-1)[mask] for im in truth[i])
        reference, half = (a + b) / 2, (a - b) / 2  # half: the mean's noise, per pixel
        noise_rmse = float(np.sqrt(np.mean(half**2)))
        truth_mean = float(reference.mean())
        truth_se = float(np.sqrt(np.sum(half**2)) / half.size)
        noise[f"{elevation:g}/{face}"] = {"rmse": noise_rmse, "mean": truth_mean}
        for mode in modes:
            values = rendered[mode][i][0].astype(np.float64).mean(-1)[mask]
            ratio = float(values.mean() / truth_mean) if truth_mean > 0 else float("nan")
            rmse = float(np.sqrt(np.mean((values - reference) ** 2)))
            rows.append(
                {
                    "elevation": elevation,
                    "face": face,
                    "mode": mode,
                    "rmse": rmse,
                    "relative_rmse": rmse / truth_mean if truth_mean > 0 else None,
                    "mean": float(values.mean()),
                    "truth_mean": truth_mean,
                    "ratio": ratio,
                    "ratio_se": abs(ratio) * truth_se / truth_mean if truth_mean > 0 else None,
                    "truth_noise_rmse": noise_rmse,
                    "pixels": int(mask.sum()),
                }
            )
    cam = config.scene.camera
    return {
        "spp": spp,
        "size": [cam.width, cam.height],
        "elevations": list(elevations),
        "faces": list(faces),
        "modes": list(modes),
        "rows": rows,
        "truth_noise": noise,
        "closest": closest(rows),
    }


def closest(rows) -> dict:
    """Per elevation and face: the mode of lowest RMSE and the mode whose mean is nearest
    the relief's (|ratio - 1|)."""
    out = {}
    for row in rows:
        key = f"{row['elevation']:g}/{row['face']}"
        best = out.setdefault(key, {"rmse": None, "ratio": None})
        by = {r["mode"]: r for r in rows if f"{r['elevation']:g}/{r['face']}" == key}
        best["rmse"] = min(by, key=lambda m: by[m]["rmse"])
        best["ratio"] = min(by, key=lambda m: abs(by[m]["ratio"] - 1.0))
    return out


def cells(data):
    """(header, rows of cells) shared by the terminal table and the markdown."""
    modes = data["modes"]
    header = ["light", "face", *(f"{m} RMSE / ratio" for m in modes), "relief noise"]
    by = {(r["elevation"], r["face"], r["mode"]): r for r in data["rows"]}
    lines = []
    for elevation in data["elevations"]:
        for face in data["faces"]:
            cells = [f"{elevation:g} deg", face]
            best = data["closest"][f"{elevation:g}/{face}"]
            for m in modes:
                r = by[(elevation, face, m)]
                rmse = f"{r['rmse']:.4f}" + ("*" if best["rmse"] == m else "")
                ratio = f"{r['ratio']:.3f}" + ("*" if best["ratio"] == m else "")
                cells.append(f"{rmse} / {ratio}")
            cells.append(f"{r['truth_noise_rmse']:.4f}")
            lines.append(cells)
    return header, lines


def markdown(data) -> str:
    """The table as GitHub markdown (* marks the closest mode per row)."""
    if "skipped" in data:
        return f"(not measured: {data['skipped']})"
    header, lines = cells(data)
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(cells) + " |" for cells in lines]
    return "\n".join(out)
