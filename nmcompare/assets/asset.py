"""One mesh file validated with no scene file: a verdict about the file, and how each
renderer would shade it.

The verdict (`check_asset`) is about the asset, not about a renderer: the checks of
`nmcompare.checks.asset` (handedness, tangent, green, encoding, seams; each per part and UV
island, on every triangle and every texel an island covers) decide it. `right` (exit 0)
when no check fails, `wrong` (exit 1) when one does, with the island, the check, the figure
and the fix named. How each renderer would shade the file is a second, separate answer
(`nmcompare.checks.compat`, in texture space, every triangle sampled): it counts toward
the verdict only for the renderers a user names (`AssetOptions.renderers`, the CLI's
`--renderer`), a team's CI for the engine it ships on.

Views stay, for pictures and the screen-space comparison with the OpenGL reference
(`views` in the detail): `config_for_asset` writes the scene a person would have written
(one object per part of the file, `albedo: material`, `camera: auto`, the default light
rig) as YAML text and reads it with `config.parse_config`, so render, validate, budget and
outputs take exactly the path a YAML scene takes; `screen_views` runs `validate.validate`
once per view and merges the per-pixel angles per (primitive, UV island). A triangle is
*seen* when a pixel centre both renderers agree on falls on it in some view; an island is
*unseen* with fewer than `MIN_ISLAND_PIXELS` compared pixels. Seen or not, every triangle is
*checked* by the asset checks and sampled by the compatibility table.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from nmcompare.checks import asset as asset_checks
from nmcompare.checks.compat import RENDERERS, VISIBLE_DEG, check_compat
from nmcompare.checks.validate import DEFAULT_TOLERANCE, AngleStats, uv_islands, validate
from nmcompare.core import budget
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import NORMAL_CONVENTIONS
from nmcompare.core.errors import UserError
from nmcompare.io import inputs, materials, outputs
from nmcompare.io.materials import ASSET_SUFFIXES, read_parts
from nmcompare.modes import TANGENT_MODES
from nmcompare.modes.material import DEFAULT_SPECULAR
from nmcompare.scene.config import (
    MATERIAL,
    MATERIALS,
    TANGENT_METHODS,
    SceneConfig,
    load_config,
    scene_from_dict,
)
from nmcompare.scene.framing import framed, view_directions
from nmcompare.scene.prepare import prepare_objects

RIGHT, WRONG = "right", "wrong"
"""The asset verdicts (a library row may also be "error": the file could not be read)."""
MIN_ISLAND_PIXELS = 16
"""Compared pixels (over all views) an island needs to be checked: a p99 of fewer is noise."""
DEFAULT_MODES = ("mitsuba", "tbn")
DEFAULT_LIGHTS = (
    {"type": "directional", "direction": [0.6, -0.65, -0.45], "irradiance": [4.0, 4.0, 4.0]},
    {"type": "directional", "direction": [-0.6, 0.65, 0.45], "irradiance": [0.6, 0.6, 0.6]},
    {"type": "constant", "radiance": [0.2, 0.2, 0.2]},
)
"""The default rig, fixed in the world so every view of one model is lit alike: a key
light from the upper left of the default view that rakes across what faces the camera
(73 degrees from the view direction, so the normal map's relief casts its shading), a dim
fill from the opposite side (views from below and behind are not black), and a dim
environment that the background and a metal's reflections show. Figures (noise, seconds)
in the README; `benchmarks/bench_materials.py --rig` measures them."""


@dataclass(frozen=True)
class AssetOptions:
    """How a mesh file is validated or read as a scene: the asset flags of `nmcompare
    validate model.glb` (`--views`, `--tangents`, `--normal-convention`, `--tolerance`,
    `--size`) as Python values, plus the modes validated and render's spp and view; None
    takes what the file implies."""

    views: int | None = None  # None: the rig of 6 axes + 8 diagonals (14)
    tangents: str | None = None  # None: 'supplied' if the file has TANGENT, else 'mikktspace'
    normal_convention: str | None = None  # OBJ only; glTF is always OpenGL
    tolerance: float = DEFAULT_TOLERANCE
    size: int = 256  # pixels per side of each view
    modes: tuple[str, ...] = DEFAULT_MODES  # tangent-space modes validated
    spp: int = 64  # samples per pixel for `nmcompare render model.glb`: "clean" (README)
    view: tuple[float, float, float] | None = None  # render's camera direction (None: default)
    material: str = "principled"  # the file's own materials; "diffuse": the albedo alone
    renderers: tuple[str, ...] = ()  # renderers whose "visibly off" makes the verdict wrong
    renderer_tolerance: float = VISIBLE_DEG  # degrees on an island's p99, for "visibly off"


def is_asset(path) -> bool:
    return Path(path).suffix.lower() in ASSET_SUFFIXES


def check_options(path: Path, options: AssetOptions) -> None:
    if options.tangents is not None and options.tangents not in TANGENT_METHODS:
        raise UserError(
            f"--tangents {options.tangents} is not valid (for {path}); use one of "
            f"{', '.join(TANGENT_METHODS)}."
        )
    if options.normal_convention is not None:
        if options.normal_convention not in NORMAL_CONVENTIONS:
            raise UserError(
                f"--normal-convention {options.normal_convention} is not valid (for {path}); "
                f"use one of {', '.join(NORMAL_CONVENTIONS)}."
            )
        if path.suffix.lower() != ".obj" and options.normal_convention != "opengl":
            raise UserError(
                f"--normal-convention {options.normal_convention}: {path} is glTF, whose "
                "normal maps are OpenGL by definition; drop the flag (it is for OBJ files)."
            )

    if not options.modes or any(m not in TANGENT_MODES for m in options.modes):
        raise UserError(
            f"modes {list(options.modes)} are not valid (for {path}); validate compares the "
            f"tangent-space modes {', '.join(TANGENT_MODES)}, each at most once."
        )
    if len(set(options.modes)) != len(options.modes):
        raise UserError(f"modes {list(options.modes)} list a mode twice (for {path}).")
    if options.material not in MATERIALS:
        raise UserError(
            f"--material {options.material} is not valid (for {path}); use one of "
            f"{', '.join(MATERIALS)}."
        )
    if options.views is not None and not 0 <= options.views <= 1000:
        raise UserError(
            f"--views {options.views} is not valid (for {path}); use 0 (no views) to 1000."
        )
    unknown = [r for r in options.renderers if r not in RENDERERS]
    if unknown or len(set(options.renderers)) != len(options.renderers):
        raise UserError(
            f"--renderer {','.join(options.renderers)} is not valid (for {path}); use a "
            f"comma-separated list of {', '.join(RENDERERS)}, each once."
        )
    if not (0 < options.renderer_tolerance < 180):
        raise UserError(
            f"--renderer-tolerance {options.renderer_tolerance} is not valid (for {path}); "
            "use a positive angle in degrees below 180."
        )
    if not 1 <= options.size <= 16384:
        raise UserError(f"the view size {options.size} is not valid; use 1 to 16384 pixels.")


def config_for_asset(path: Path, options: AssetOptions = AssetOptions()) -> SceneConfig:
    """The scene config a mesh file implies (see the module docstring); its YAML text is
    `config.text` (and goes into the EXR header like a scene file's)."""

    path = Path(path)
    check_options(path, options)
    if not is_asset(path):
        raise UserError(
            f"{path}: not a mesh file nmcompare reads materials from; use "
            f"{', '.join(ASSET_SUFFIXES)}."
        )
    what = inputs.describe_path(path)
    if what == "missing":
        raise UserError(
            f"{path}: no such mesh file (resolved to {inputs.resolve(path)}); fix the path."
        )
    if what is not None:
        raise UserError(f"{path}: the mesh file is {what}, not a regular file; fix the path.")
    parts = materials.read_parts(path, str(path))
    if not parts:
        raise UserError(f"{path}: the file has no triangles to validate; export its faces.")
    objects = []
    for p in parts:
        obj = {"mesh": path.name, "part": p.part}
        if p.albedo_texture:
            obj.update(albedo=MATERIAL, albedo_factor=list(p.albedo_factor))
        else:
            obj["albedo"] = list(p.albedo_factor)
        if p.normal_texture:
            obj.update(normal_map=MATERIAL, normal_scale=p.normal_scale)
            obj["normal_convention"] = options.normal_convention or p.convention
        # The intended frame: the part's own TANGENT, or MikkTSpace where it has none.
        obj["tangents"] = options.tangents or ("supplied" if p.has_tangents else "mikktspace")
        if options.material == "principled":
            obj.update(_principled_keys(p))
        objects.append(obj)
    camera = {"auto": True, "width": options.size, "height": options.size}
    if options.view is not None:
        camera["view"] = list(options.view)
    scene = {
        "name": re.sub(r"[^A-Za-z0-9_.-]", "_", path.name)[:200].lstrip(".") or "asset",
        "camera": camera,
        "render": {"spp": options.spp},
        "objects": objects,
        "lights": [dict(light) for light in DEFAULT_LIGHTS],
    }
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml's, where PyYAML has it
    body = yaml.dump(scene, Dumper=dumper, sort_keys=False, default_flow_style=None)
    return scene_from_dict(scene, path, f"# scene nmcompare made for {path.name}\n" + body)


def _principled_keys(p) -> dict:
    """The object keys of a part's metallic-roughness material and emission
    (`nmcompare.modes.material`): a texture as `material` with its factor, else the factor."""
    keys = {"material": "principled"}
    for key, textured, factor in (
        ("roughness", p.roughness_texture, p.roughness),
        ("metallic", p.metallic_texture, p.metallic),
    ):
        keys.update({key: MATERIAL, f"{key}_factor": factor} if textured else {key: factor})
    if p.specular != DEFAULT_SPECULAR:
        keys["specular"] = p.specular
    if any(c > 0 for c in p.emission):
        if p.emission_texture:
            keys.update(emission=MATERIAL, emission_factor=list(p.emission))
        else:
            keys["emission"] = list(p.emission)
    return keys


def load_scene(path, options: AssetOptions = AssetOptions()) -> SceneConfig:
    """A scene from a YAML file, a mesh file or a packaged scene's name.

    Parameters
    ----------
    path : str or Path
        A scene YAML file; a mesh file (.gltf, .glb, .obj: its own materials, an automatic
        camera, the default light rig); or the name of a packaged scene (`cube`,
        `mirrored`, `hard/degenerate_uv`, see `nmcompare.data`).
    options : AssetOptions
        For mesh files: views, tangents, normal convention, tolerance, size, modes, spp.

    Returns
    -------
    SceneConfig
        The validated scene; every problem in it is one `UserError` sentence.
    """

    return config_for_asset(Path(path), options) if is_asset(path) else load_config(path)


def part_materials(config: SceneConfig) -> list:
    return read_parts(config.path, str(config.path))


def validate_asset(path: Path, out_dir: Path, options: AssetOptions = AssetOptions()) -> dict:
    """Validate one mesh file and write OUT/<name>.asset.json (committed as one set).

    Parameters
    ----------
    path : str or Path
        A .gltf, .glb or .obj file.
    out_dir : str or Path
        The output folder.
    options : AssetOptions
        Views, tangents, normal convention, tolerances, size, modes and the renderers
        whose compatibility counts toward the verdict.

    Returns
    -------
    dict
        The asset's summary row (plain JSON types): its verdict ("right" or "wrong"), the
        failed checks with their fix, each renderer's islands visibly off, coverage, seconds.
    """
    return validate_and_write(Path(path), Path(out_dir), options)[0]


def validate_and_write(path: Path, out_dir, options: AssetOptions, holder=None):
    """(row, detail, written paths); `holder.outputs` is set to the OutputSet (the CLI's
    signal handling reads it)."""

    out_dir = outputs.ensure_output_dir(out_dir)
    config = config_for_asset(path, options)
    name = f"{config.scene.name}.asset.json"
    outputs.check_targets(out_dir, [name])  # before minutes of work
    with outputs.output_lock(out_dir), outputs.OutputSet(out_dir) as outs:
        if holder is not None:
            holder.outputs = outs
        row, detail = check_asset(path, options)
        text = json.dumps({**row, **detail}, indent=1)
        outs.stage(name, lambda temp: Path(temp).write_text(text))
        written = outs.commit()
    return row, detail, written


# ------------------------------------------------------------------------------- CLI


def check_asset(path: Path, options: AssetOptions = AssetOptions()) -> tuple[dict, dict]:
    """(summary row, detail), nothing written: the verdict from the asset checks, the
    renderer compatibility table, and (with views) the screen-space comparison per view.

    Parameters
    ----------
    path : Path
        A .gltf, .glb or .obj file.
    options : AssetOptions
        Views, tangents, normal convention, tolerances, size, modes and the renderers
        whose compatibility counts toward the verdict.

    Returns
    -------
    tuple of dict
        The summary row (`verdict` "right" or "wrong", the failed checks with their fix,
        each renderer's islands visibly off, coverage, seconds) and the detail (every
        check's rows, the compatibility table, the views), plain JSON types.
    """
    start = time.perf_counter()
    config = config_for_asset(path, options)
    parts = part_materials(config)
    objects = prepare_objects(config)
    job = budget.estimate_job(config, list(options.modes), 1, objects, validate=True)
    budget.check_fits(job, str(path))
    seconds = {"prepare": time.perf_counter() - start}
    clock = time.perf_counter()
    checks = asset_checks.check_asset(path, options.normal_convention)
    seconds["checks"] = time.perf_counter() - clock
    islands = [
        uv_islands(o.mesh.positions, o.mesh.normals, o.mesh.uvs, o.mesh.faces) for o in objects
    ]
    clock = time.perf_counter()
    compat = check_compat(config, objects, tuple(RENDERERS), options.renderer_tolerance, islands)
    seconds["compatibility"] = time.perf_counter() - clock
    clock = time.perf_counter()
    views = screen_views(path, config, objects, parts, islands, options)
    seconds["views"] = time.perf_counter() - clock
    seconds["total"] = time.perf_counter() - start
    row = _summary(path, objects, parts, checks, compat, views, options, seconds)
    detail = {
        "scene": config.scene.name,
        "options": asdict(options),
        "verdict_rule": "wrong when an asset check fails (or, with --renderer, when a named "
        "renderer shades an island visibly off); right otherwise",
        "checks": [r.to_json() for r in checks.results],
        "stage_seconds": {k: float(v) for k, v in seconds.items()},
        "check_seconds": checks.seconds,
        "compatibility": compat.to_json(),
        "views": views["detail"] if views else None,
    }
    return row, detail


def screen_views(path, config, objects, parts, islands, options: AssetOptions) -> dict | None:
    """The screen-space comparison with the OpenGL reference from `options.views` views (None
    for 0): per view the compared pixels and each mode's p99, per island the angles merged
    over the views and the area seen. For pictures and the lab's per-pixel check; the
    verdict does not depend on it."""
    directions = view_directions(options.views) if options.views != 0 else []
    if not directions:
        return None
    load_mitsuba(config.scene.render.variant)
    modes = list(options.modes)
    counts = [int(island.max()) + 1 for island, _ in islands]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    seen = [np.zeros(len(o.mesh.faces), bool) for o in objects]
    angles = {m: [] for m in modes}  # per view: (global island key, angle) of compared px
    causes: dict[tuple[str, int], tuple[int, str]] = {}  # (mode, key) -> (pixels, cause)
    views = []
    points = [o.mesh.positions for o in objects]
    cache: dict = {}  # vertex buffers, Mitsuba scene and BSDFs: built once for every view
    for direction in directions:
        camera = framed(
            config.scene.camera.model_copy(update={"view": direction}), points, str(path)
        )
        one = SceneConfig(config.scene.model_copy(update={"camera": camera}), config.path, "")
        report = validate(
            one, objects, modes=modes, tolerance=options.tolerance, shading_check=False,
            islands=islands, cache=cache,
        )  # fmt: skip
        ids = report.pixel_ids
        mask = ids["object"] >= 0
        obj, prim, isl = ids["object"][mask], ids["prim"][mask], ids["island"][mask]
        for k in range(len(objects)):
            seen[k] |= np.bincount(prim[obj == k], minlength=len(seen[k])) > 0
        key = offsets[obj] + isl
        for mode in modes:
            angles[mode].append((key, report.angle_images[mode][mask]))
            for name, cause in report.modes[mode].diagnosis.items():
                k, i = (int(x) for x in re.findall(r"\d+", name)[:2])
                g = int(offsets[k] + i)
                pixels = report.modes[mode].per_island[name].pixels
                if pixels > causes.get((mode, g), (0, ""))[0]:
                    causes[(mode, g)] = (pixels, cause)
        views.append(
            {
                "view": list(direction),
                "compared_px": int(mask.sum()),
                **{f"{m}_p99_deg": report.modes[m].overall.p99 for m in modes},
            }
        )
    island_rows = _merge(objects, parts, islands, offsets, seen, angles, causes, options)
    triangles = sum(len(s) for s in seen)
    mapped = [r for r in island_rows if r["normal_map"]]
    return {
        "seen": float(sum(int(s.sum()) for s in seen) / triangles) if triangles else 0.0,
        "islands_unseen": sum(r["status"] == "unseen" for r in mapped),
        "detail": {
            "tolerance_deg": options.tolerance,
            "modes": modes,
            "min_island_px": MIN_ISLAND_PIXELS,
            "coverage_rule": "a triangle is seen when a compared pixel centre falls on it in "
            "some view; an island is unseen with fewer than min_island_px compared pixels",
            "views": views,
            "islands": island_rows,
        },
    }


def _merge(objects, parts, islands, offsets, seen, angles, causes, options) -> list[dict]:
    """Per-island rows: angle statistics over every view's compared pixels, area seen."""
    total = int(offsets[-1])
    area_all, area_seen = np.zeros(total), np.zeros(total)
    for k, o in enumerate(objects):
        p = o.mesh.positions[o.mesh.faces]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        key = offsets[k] + islands[k][0]
        area_all += np.bincount(key, area, minlength=total)
        area_seen += np.bincount(key[seen[k]], area[seen[k]], minlength=total)
    stats: dict[str, list[AngleStats]] = {}
    for mode, chunks in angles.items():
        key = np.concatenate([c[0] for c in chunks]) if chunks else np.zeros(0, np.int64)
        value = np.concatenate([c[1] for c in chunks]) if chunks else np.zeros(0, np.float32)
        order = np.argsort(key, kind="stable")
        value = value[order]
        ends = np.cumsum(np.bincount(key, minlength=total))
        starts = ends - np.bincount(key, minlength=total)
        stats[mode] = [
            AngleStats.of(value[s:e], options.tolerance) for s, e in zip(starts, ends, strict=True)
        ]
    rows = []
    for k, o in enumerate(objects):
        for i in range(int(offsets[k + 1] - offsets[k])):
            g = int(offsets[k] + i)
            pixels = stats[next(iter(stats))][g].pixels if stats else 0
            checked = pixels >= MIN_ISLAND_PIXELS
            per_mode = {}
            status = "unseen" if not checked else "agrees"
            for mode in stats:
                s = stats[mode][g]
                agrees = s.p99 <= options.tolerance
                if checked and not agrees:
                    status = "disagrees"
                cause = causes.get((mode, g), (0, None))[1] if checked and not agrees else None
                if checked and not agrees and cause is None:
                    cause = "over tolerance only when the views are merged"
                per_mode[mode] = {**asdict(s), "cause": cause}
            rows.append(
                {
                    "primitive": k,
                    "part": parts[k].label,
                    "material": parts[k].material,
                    "island": i,
                    "mirrored": bool(islands[k][1][i] < 0),
                    "normal_map": o.normal_map is not None,
                    "pixels": int(pixels),
                    "area_seen": float(area_seen[g] / area_all[g]) if area_all[g] > 0 else 0.0,
                    "status": status if o.normal_map is not None else "no normal map",
                    "modes": per_mode,
                }
            )
    return rows


def _summary(path, objects, parts, checks, compat, views, options, seconds) -> dict:
    """The asset's row: its verdict and why, in plain JSON types (a library's assets.jsonl)."""
    failed = []
    for result in checks.failed:
        rows = result.failing_rows()
        islands = [r.island if r.pair is None else list(r.pair) for r in rows]
        failed.append(
            {
                "check": result.name,
                "part": result.part,
                "figure": result.figure,
                "unit": result.unit,
                "tolerance": result.tolerance,
                "islands": islands,
                "message": result.message,
                "fix": result.fix,
            }
        )
    renderers = {}
    for name, r in compat.renderers.items():
        worst = r.worst
        renderers[name] = {
            "islands_visibly_off": sum(i.visibly_off for i in r.islands),
            "islands": len(r.checked),
            "worst_p99_deg": float(worst.p99) if worst else None,
            "worst": {"part": worst.part, "island": worst.island, "mirrored": worst.mirrored}
            if worst
            else None,
            "counts": name in options.renderers,
            "fix": RENDERERS[name].fix,
        }
    off = compat.visibly_off(list(options.renderers)) if options.renderers else []
    triangles = sum(p.triangles for p in compat.parts)
    sampled = sum(p.triangles_sampled for p in compat.parts)
    return {
        "asset": str(path),
        "verdict": WRONG if failed or off else RIGHT,
        "failed": failed,
        "checks": {
            name: asset_checks.worst_status(r.status for r in checks.results if r.name == name)
            for name in asset_checks.CHECKS
        },
        "renderers_off": off,
        "renderers": renderers,
        "primitives": len(objects),
        "islands": int(sum(p.islands for p in compat.parts)),
        "coverage": {
            "triangles_checked": float(sampled / triangles) if triangles else 1.0,
            "triangles_seen": views["seen"] if views else None,
            "islands_unseen": views["islands_unseen"] if views else None,
        },
        "not_checked": [parts[k].label for k, o in enumerate(objects) if o.normal_map is None],
        "seconds": float(seconds["total"]),
        "error": None,
    }
