"""Tangent validation: the path tracer's shading normals against the OpenGL reference.

For each mode that has a tangent space, the angle between Mitsuba's first-hit shading
normal and the rasterizer's (the lab's own TBN pipeline), per pixel. Both sample pixel
centres, so pixel (i, j) is the same surface point in both; only pixels where both see
the same object and triangle are compared.

A mode *agrees* when its 99th-percentile angle is within the tolerance: a handful of
pixels may legitimately differ (Mitsuba's `flip_invalid_normals`, our own bend toward a
grazing viewer), a wrong tangent frame moves far more than 1% of them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from nmcompare.checks import raster
from nmcompare.checks.raster import rasterize
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import uv_area_sign
from nmcompare.core.signals import import_held
from nmcompare.io.outputs import deferred_signals
from nmcompare.modes import TANGENT_MODES  # modes whose normal goes through a tangent frame
from nmcompare.rendering.renderer import finite_normals, mode_normals
from nmcompare.scene.build import build_scene
from nmcompare.scene.config import SceneConfig
from nmcompare.scene.prepare import PreparedObject

DEFAULT_TOLERANCE = 0.5  # degrees, on the 99th percentile
SHADING_TOLERANCE = 1e-3  # shading check: largest error of the n.l factor per pixel


@dataclass
class AngleStats:
    pixels: int
    mean: float
    p95: float
    p99: float
    max: float
    over: float  # share of pixels over the tolerance

    @classmethod
    def of(cls, angles: np.ndarray, tolerance: float) -> AngleStats:
        if angles.size == 0:
            return cls(0, 0.0, 0.0, 0.0, 0.0, 0.0)
        return cls(
            int(angles.size),
            float(angles.mean()),
            float(np.percentile(angles, 95)),
            float(np.percentile(angles, 99)),
            float(angles.max()),
            float((angles > tolerance).mean()),
        )


@dataclass
class ModeReport:
    mode: str
    overall: AngleStats
    per_object: dict[str, AngleStats]
    per_island: dict[str, AngleStats]  # "object 0 / island 3" (a cube face is an island)
    agrees: bool
    policy_share: float = 0.0
    """Share of compared pixels whose shading normal the below-surface policy changed
    (viewer behind the mapped normal: `tbn` bends it, Mitsuba flips it). The angle is
    measured before the policy, so these pixels still validate the tangent frame."""
    undefined_normals: int = 0
    """Pixels where the mode's normal is NaN (Mitsuba's frame where dp/du is parallel to
    n); they count as 180 degrees."""
    diagnosis: dict[str, str] = field(default_factory=dict)
    """For each disagreeing island: the classic mistake that explains it (see `diagnose`)."""


@dataclass
class ShadingCheck:
    """Raster Lambert vs the path tracer's direct light for `tbn` (deterministic set-up).

    Relative errors are |traced - raster| / (albedo / pi * sum of irradiance), the error
    of the n.l factor, per interior pixel.
    """

    pixels: int
    max_relative: float
    p99_relative: float
    lights: str

    @property
    def agrees(self) -> bool:
        return self.pixels > 0 and self.max_relative <= SHADING_TOLERANCE


@dataclass
class ValidationReport:
    scene: str
    tolerance: float
    modes: dict[str, ModeReport]
    shading: ShadingCheck | None = None
    angle_images: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    normal_images: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    policy_masks: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    compared: np.ndarray | None = field(default=None, repr=False)
    pixel_ids: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    """Per pixel: 'object', 'prim' (triangle) and 'island' indices, -1 where not compared
    (`nmcompare.assets.asset` merges views and measures coverage with them)."""

    @property
    def disagreeing(self) -> list[str]:
        """Modes whose normals disagree, plus 'shading check' when that fails."""
        out = [m for m, r in self.modes.items() if not r.agrees]
        if self.shading is not None and not self.shading.agrees:
            out.append("shading check")
        return out

    @property
    def exit_code(self) -> int:
        return 1 if self.disagreeing else 0

    def to_json(self) -> dict:
        return {
            "scene": self.scene,
            "tolerance_deg": self.tolerance,
            "criterion": "p99 angle <= tolerance",
            "modes": {m: asdict(r) for m, r in self.modes.items()},
            "shading_check": (
                {**asdict(self.shading), "agrees": self.shading.agrees} if self.shading else None
            ),
            "disagreeing": self.disagreeing,
        }


def raster_inputs(config: SceneConfig, objects: list[PreparedObject], cache=None):
    """The rasterizer's camera, objects and lights for the same scene; with `cache` (a dict
    kept by the caller over several cameras) each object's vertex buffer is built once."""

    cam = config.scene.camera
    near, far = cam.clip_planes()
    camera = raster.RasterCamera(
        cam.origin, cam.target, cam.up, cam.fov, cam.width, cam.height, near, far
    )
    flat = np.array([[[0.5, 0.5, 1.0]]], np.float32)
    robjects = [
        raster.RasterObject(
            positions=o.mesh.positions,
            normals=o.mesh.normals,
            uvs=o.mesh.uvs,
            tangents=o.tangents,
            faces=o.mesh.faces,
            albedo=o.albedo,
            normal_map=o.normal_map if o.normal_map is not None else flat,
            filter=o.filter,
            vertex_data=None if cache is None else cache.get(("raster", k)),
        )
        for k, o in enumerate(objects)
    ]
    if cache is not None:
        for k, robj in enumerate(robjects):
            if robj.vertex_data is None:
                robj.vertex_data = cache[("raster", k)] = raster.vertex_data(robj)
    lights = []
    for light in config.scene.lights:
        if light.type == "point":
            lights.append(raster.PointLight(light.position, light.intensity))
        elif light.type == "directional":
            lights.append(raster.DirectionalLight(light.direction, light.irradiance))
    return camera, robjects, lights


def uv_islands(positions, normals, uvs, faces) -> tuple[np.ndarray, np.ndarray]:
    """(island index per face, UV orientation per island: +1, or -1 where mirrored).

    Faces join through corners with equal position, normal and UV *and* the same UV
    orientation, so a cube's faces are separate islands, and so are the two halves of a
    mirrored layout even where they share the seam's vertices. Islands are numbered in
    order of their first face. Connected components of the face-corner graph (scipy),
    linear in the faces: no propagation whose rounds grow with an island's diameter.
    """
    coo_matrix = import_held("scipy.sparse").coo_matrix  # held: see `import_held`
    connected_components = import_held("scipy.sparse.csgraph").connected_components

    # Rows as bytes (-0.0 made +0.0 first, so equal numbers weld): one sort, not a
    # lexicographic compare of float columns.
    keys = np.ascontiguousarray(np.concatenate([positions, normals, uvs], axis=1) + 0.0)
    rows = keys.view(np.dtype((np.void, keys.dtype.itemsize * keys.shape[1]))).ravel()
    _, welded = np.unique(rows, return_inverse=True)
    tri = uvs[faces]
    orientation = np.where(uv_area_sign(tri[:, 0], tri[:, 1], tri[:, 2]) < 0, -1, 1)
    nf = len(faces)
    corners = welded.reshape(-1)[faces.reshape(-1)].reshape(faces.shape) * 2
    corners += (orientation < 0)[:, None]  # one node per (vertex, orientation)
    face_of = np.repeat(np.arange(nf), 3)
    nodes = nf + int(corners.max()) + 1
    graph = coo_matrix(
        (np.ones(3 * nf, np.int8), (face_of, nf + corners.ravel())), shape=(nodes, nodes)
    )
    _, component = connected_components(graph, directed=False)
    first_face = np.full(component.max() + 1, nf)
    np.minimum.at(first_face, component[:nf], np.arange(nf))
    label = first_face[component[:nf]]
    _, first, island = np.unique(label, return_index=True, return_inverse=True)
    return island, orientation[first]


# Classic tangent-space mistakes, as what they do to a normal's tangent-space (x, y, z).
MISTAKES = (
    ("green flipped: a lost handedness sign (mirrored UVs) or a DirectX map read as "
     "OpenGL", lambda x, y, z: (x, -y, z)),
    ("red flipped: U mirrored in the tangent (or a map with flipped red)",
     lambda x, y, z: (-x, y, z)),
    ("tangent and bitangent swapped", lambda x, y, z: (y, x, z)),
    ("frame rotated by 90 degrees", lambda x, y, z: (-y, x, z)),
    ("frame rotated by -90 degrees", lambda x, y, z: (y, -x, z)),
    ("frame rotated by 180 degrees (both red and green flipped)", lambda x, y, z: (-x, -y, z)),
)  # fmt: skip


def diagnose(normals: np.ndarray, ras, mask: np.ndarray, tolerance: float) -> str:
    """Which classic mistake, undone, makes `normals` match the raster's on `mask`.

    The path tracer's normal is written in the raster's own tangent frame (T, B, N per
    pixel); each entry of MISTAKES is tried on those components, and the first whose p99
    angle falls within `tolerance` names the likely cause.
    """
    n = ras.vertex_normal[mask].astype(np.float64)
    t = ras.tangent[mask][:, :3].astype(np.float64)
    b = ras.tangent[mask][:, 3:] * np.cross(n, t)
    p = normals[mask].astype(np.float64)
    local = (np.sum(p * t, -1), np.sum(p * b, -1), np.sum(p * n, -1))
    reference = ras.normal[mask]
    for name, undo in MISTAKES:
        x, y, z = undo(*local)
        fixed = x[:, None] * t + y[:, None] * b + z[:, None] * n
        if np.percentile(angles_deg(fixed, reference), 99) <= tolerance:
            return name
    return "no simple remap of the frame explains it: check UVs, the texel lookup or the map"


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors, stable for small angles (atan2 of |a x b| and a . b)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


def validate(
    config: SceneConfig,
    objects: list[PreparedObject],
    modes: list[str] | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    reference_objects: list[PreparedObject] | None = None,
    shading_check: bool = True,
    islands: list[tuple[np.ndarray, np.ndarray]] | None = None,
    cache: dict | None = None,
) -> ValidationReport:
    """Compare each tangent-space mode's first-hit normals with the OpenGL reference's,
    pixel by pixel.

    Parameters
    ----------
    config : SceneConfig
        The scene (its camera decides the pixels compared).
    objects : list of PreparedObject
        `nmcompare.prepare(config)`.
    modes : list of str, optional
        Tangent-space modes to compare (default: the scene's, else all of them).
    tolerance : float
        Degrees allowed on the 99th percentile of each mode's angles.
    reference_objects : list of PreparedObject, optional
        What the rasterizer draws (default: `objects`); deliberately broken `objects` show
        what a wrong tangent looks like.
    shading_check : bool
        Also hold `tbn`'s direct light to the raster's Lambert (a lone convex object).
    islands : list, optional
        `uv_islands` of each reference object, when the caller has them (several views).
    cache : dict, optional
        Kept by a caller over calls that differ only in the camera: vertex buffers, the
        Mitsuba scene and the bound BSDFs are built once.

    Returns
    -------
    ValidationReport
        Per mode the angle statistics overall, per object and per UV island, the likely
        cause of each disagreeing island, and the per-pixel angle images.
    """

    modes = [m for m in (modes or config.scene.modes) if m in TANGENT_MODES] or list(TANGENT_MODES)
    reference_objects = reference_objects or objects
    raster_cache = None if cache is None else cache.setdefault("raster", {})
    ras = rasterize(*raster_inputs(config, reference_objects, raster_cache))
    hit, normals = mode_normals(
        config, objects, modes, None if cache is None else cache.setdefault("mitsuba", {})
    )
    compared = (
        hit.valid & ras.mask & (hit.object_id == ras.object_id) & (hit.prim_id == ras.prim_id)
    )
    islands, orientations = zip(
        *(
            islands
            or [
                uv_islands(o.mesh.positions, o.mesh.normals, o.mesh.uvs, o.mesh.faces)
                for o in reference_objects
            ]
        ),
        strict=True,
    )
    island_of_pixel = np.full(hit.valid.shape, -1)
    for k, island in enumerate(islands):
        here = compared & (hit.object_id == k)
        island_of_pixel[here] = island[hit.prim_id[here]]
    report = ValidationReport(config.scene.name, tolerance, {}, compared=compared)
    report.pixel_ids = {
        "object": np.where(compared, hit.object_id, -1),
        "prim": np.where(compared, hit.prim_id, -1),
        "island": island_of_pixel,
    }
    report.normal_images["raster"] = ras.normal
    for mode in modes:
        mapped, _ = finite_normals(normals[mode]["mapped_normal"])
        undefined = int((compared & ~np.isfinite(normals[mode]["mapped_normal"]).all(-1)).sum())
        used, _ = finite_normals(normals[mode]["normal"])
        angle = np.where(compared, angles_deg(mapped, ras.normal), 0.0).astype(np.float32)
        angle[compared & ~mapped.any(axis=-1)] = 180.0  # an undefined normal: worst case
        policy = compared & (angles_deg(used, mapped) > 1e-3)
        report.angle_images[mode] = angle
        report.normal_images[mode] = mapped
        report.policy_masks[mode] = policy
        per_object, per_island, diagnosis = {}, {}, {}
        for k in range(len(reference_objects)):
            in_object = compared & (hit.object_id == k)
            per_object[f"object {k}"] = AngleStats.of(angle[in_object], tolerance)
            for i in np.unique(island_of_pixel[in_object]):
                mask = in_object & (island_of_pixel == i)
                mirrored = " (mirrored)" if orientations[k][i] < 0 else ""
                name = f"object {k} / island {i}{mirrored}"
                per_island[name] = AngleStats.of(angle[mask], tolerance)
                if per_island[name].p99 > tolerance and per_island[name].pixels:
                    nan = mask & ~np.isfinite(normals[mode]["mapped_normal"]).all(-1)
                    if nan.sum() > 0.01 * mask.sum():
                        diagnosis[name] = (
                            f"the frame is undefined (NaN) on {100 * nan.sum() / mask.sum():.0f}%"
                            " of its pixels: dp/du is parallel to the normal or zero there"
                        )
                    else:
                        diagnosis[name] = diagnose(mapped, ras, mask & ~nan, tolerance)
        overall = AngleStats.of(angle[compared], tolerance)
        report.modes[mode] = ModeReport(
            mode,
            overall,
            per_object,
            per_island,
            agrees=overall.pixels > 0 and overall.p99 <= tolerance,  # nothing seen: no verdict
            policy_share=float(policy[compared].mean()) if compared.any() else 0.0,
            undefined_normals=undefined,
            diagnosis=diagnosis,
        )
    convex = len(objects) == 1 and objects[0].convex  # the raster casts no shadows
    lambert = all(o.config.material == "diffuse" and o.emission is None for o in objects)
    if shading_check and "tbn" in modes and convex and lambert:  # the raster's is Lambert
        report.shading = check_shading(config, objects, ras, compared & ~report.policy_masks["tbn"])
    return report


def check_shading(config, objects, ras, compared) -> ShadingCheck | None:
    """`tbn` under the scene's point and directional lights, one sample at each pixel
    centre (stratified, no jitter) and one emitter sample per light (a render per light),
    against the raster's Lambert.

    Deterministic, so the two must agree per pixel up to float rounding. Pixels where
    the below-surface policy bent the normal are left out by the caller (the lab's
    shader has no such policy). Returns None when the scene has no point or directional
    light; constant lights are left out.
    """

    lights = [light for light in config.scene.lights if light.type != "constant"]
    if not lights:
        return None
    mi = load_mitsuba(config.scene.render.variant)
    traced = 0.0
    for light in lights:  # one light per render: light selection would add noise
        one = SceneConfig(config.scene.model_copy(update={"lights": [light]}), config.path, "")
        with deferred_signals():  # a signal lands between passes (renderer.first_hit)
            scene, _ = build_scene(
                mi,
                one,
                objects,
                "tbn",
                integrator={"type": "direct", "emitter_samples": 1, "bsdf_samples": 0},
                sampler={"type": "stratified", "sample_count": 1, "jitter": False},
            )
            traced = traced + np.array(mi.render(scene, spp=1))[..., :3]
    inner = compared & _interior(compared)
    ref = ras.direct[inner]
    # Relative to the pixel's head-on value albedo / pi * sum(E): the error of the cosine
    # factor n.l. Relative to the pixel itself is ill-conditioned at the terminator
    # (n.l -> 0), where float32 normals 1e-5 rad apart already differ by a percent.
    head_on = ras.albedo[inner] / np.pi * _irradiance(lights, ras.position[inner])
    rel = (np.abs(traced[inner] - ref) / np.maximum(head_on, 1e-12)).max(axis=-1)
    if rel.size == 0:
        return ShadingCheck(0, 0.0, 0.0, ", ".join(light.type for light in lights))
    return ShadingCheck(
        int(rel.size),
        float(rel.max()),
        float(np.percentile(rel, 99)),
        ", ".join(light.type for light in lights),
    )


def _irradiance(lights, points: np.ndarray) -> np.ndarray:
    """Sum of the lights' irradiance at `points` on a surface facing each light."""
    total = np.zeros_like(points)
    for light in lights:
        if light.type == "point":
            d2 = np.sum((np.asarray(light.position) - points) ** 2, axis=-1, keepdims=True)
            total += np.asarray(light.intensity) / d2
        else:
            total += np.asarray(light.irradiance)
    return total


def _interior(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood is all in `mask` (the image border is outside)."""
    padded = np.pad(mask, 1, constant_values=False)
    h, w = mask.shape
    inner = mask.copy()
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            inner &= padded[dy : dy + h, dx : dx + w]
    return inner
