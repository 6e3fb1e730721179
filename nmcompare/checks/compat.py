"""Renderer compatibility: how each renderer's tangent frame would shade an asset, against
the shading the asset intends, per UV island, in texture space.

The intended shading (the reference) is glTF's: the file's TANGENT, or MikkTSpace computed
from its positions, normals and UVs when it has none, with the bitangent B = w cross(N, T)
built per pixel; it is the OpenGL raster's lab TBN shader, evaluated by `uv_raster` at
every covered texel centre of every island (and once on each triangle no centre fell on),
so occlusion leaves nothing unchecked and every triangle is sampled.

At those same surface points (part, face, barycentrics) each renderer's frame maps the same
decoded texel:

- Mitsuba modes (`mitsuba`, `tbn`) through Mitsuba itself: a `PreliminaryIntersection3f`
  from the primitive index and barycentrics goes to the mesh's own
  `compute_surface_interaction`, with a ray arriving along the face normal (no flip policy
  triggers), and the mode's `Shading.mapped_normal` is evaluated there. One mesh per part,
  built once and shared by the modes.
- Engine frames in numpy, from the same vertex data, each with its source (`RENDERERS`).
  A shader's screen-space derivatives reduce, inside one triangle, to the triangle's own
  dP/du and dP/dv (see `threejs_derivative_frame`), so texture space loses nothing.

Per (renderer, part, island): samples, mean, p95, p99 and max angle to the reference, and
whether the island would look *visibly off* (p99 over `VISIBLE_DEG`). Statistics are per
texel (what the map stores), not per world area.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from nmcompare.checks.uv_raster import UVSamples, part_object, rasterize_uv, shared_targets
from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.core.tangents import compute_tangents
from nmcompare.scene.build import mitsuba_mesh, shading_for
from nmcompare.scene.groups import group_objects

VISIBLE_DEG = 2.0
"""Default "visibly off" threshold on an island's p99 angle, in degrees. A normal tilted by
d changes a Lambertian n.l by up to sin(d) of the incident light (2 degrees: 3.5%), about
twice the 1-2% luminance contrast an eye detects in a smooth region, and moves a mirror
highlight by 2d; below it a difference needs a side-by-side flip to be seen, above it a
patch shades differently in ordinary light. Measured on the Khronos samples (see the
project notes): frames that all follow glTF (per-pixel or per-vertex bitangent, normalised
or not) stay within p99 0.5 degree on NormalTangentTest, NormalTangentMirrorTest, BoomBox and
WaterBottle; a lost handedness costs tens of degrees (118 on NormalTangentMirrorTest's
mirrored islands). Between the two, islands whose vertex normals or tangents turn by 90
degrees or more within one triangle (Avocado, Lantern, StainedGlassLamp) differ by 3-8
degrees between any two such frames, so they are reported as visibly off for every
renderer that does not build the reference's exact frame: `over` (the share of samples past
the threshold) tells a patch of a few triangles from a whole island. The lab's 0.5 degree
tolerance is for validating an implementation, not for what a viewer sees."""
MAX_SAMPLES = 1_000_000
"""Texel centres sampled per part (`uv_raster`'s cap over the islands' boxes): about a
1024 x 1024 grid, so a 2k map is sampled every second texel and a 4k map every fourth, in
each direction; every triangle still gets a sample. Hundreds of samples per island are
plenty for a p99, and the cost is linear in them."""
CHUNK = 1 << 20
"""Samples per Mitsuba kernel launch and numpy block (bounded temporaries)."""
DEGENERATE_UV = 1e-12
"""A face whose UV area (in units of the map, squared) is below this has no dP/du, and one
whose world area is below this times its squared edge lengths has no normal of its own (a
UV sphere's pole triangles): no renderer shows them, so their samples are skipped
(counted) rather than compared. Production assets carry such faces."""


# ------------------------------------------------------------------ sample geometry


@dataclass
class SampleGeometry:
    """What every frame needs at a block of samples, float64, one row per sample."""

    normal: np.ndarray  # interpolated per-vertex unit normals (not renormalised)
    tangent: np.ndarray  # interpolated per-vertex unit reference tangents (not renormalised)
    bitangent: np.ndarray  # interpolated per-vertex w * cross(N, T) (unit per vertex)
    sign: np.ndarray  # interpolated w (+-1 at vertices)
    dp_du: np.ndarray  # the face's dP/du (OpenGL UVs)
    dp_dv: np.ndarray  # the face's dP/dv
    uv_sign: np.ndarray  # sign of the face's UV area relative to its winding (MikkTSpace's w)
    texel: np.ndarray  # decoded tangent-space normal, unit
    mikk_tangent: np.ndarray | None = None  # MikkTSpace per corner, interpolated (recomputed)
    mikk_sign: np.ndarray | None = None


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product (np.cross is several times slower on (N, 3) rows)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _mix(x: np.ndarray, t: np.ndarray, b: np.ndarray, n: np.ndarray) -> np.ndarray:
    """normalize(x T + y B + z N) for tangent-space normals x (rows)."""
    return _unit(x[:, :1] * t + x[:, 1:2] * b + x[:, 2:] * n)


def _face_derivatives(positions, uvs, faces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dP/du, dP/dv, sign of the UV area) per face, float64, OpenGL-convention UVs. A face
    with no UV area or no world area (`DEGENERATE_UV`) gets zeros."""
    p = np.asarray(positions, np.float64)[faces]
    t = np.asarray(uvs, np.float64)[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    area = np.linalg.norm(_cross(e1, e2), axis=1)
    ok = (np.abs(det) > DEGENERATE_UV) & (
        area > DEGENERATE_UV * (np.sum(e1 * e1, axis=1) + np.sum(e2 * e2, axis=1))
    )
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)[:, None]
    dp_du = (e1 * d2[:, 1:] - e2 * d1[:, 1:]) * inv
    dp_dv = (e2 * d1[:, :1] - e1 * d2[:, :1]) * inv
    return dp_du, dp_dv, np.where(ok, np.sign(det), 0.0)


def _interpolate(values: np.ndarray, corners: np.ndarray, bary: np.ndarray) -> np.ndarray:
    b1, b2 = bary[:, :1], bary[:, 1:]
    return (
        (1.0 - b1 - b2) * values[corners[:, 0]]
        + b1 * values[corners[:, 1]]
        + b2 * values[corners[:, 2]]
    )


# ------------------------------------------------------------------ engine frames


def lab_frame(g: SampleGeometry, tangent=None, sign=None) -> np.ndarray:
    """glTF's intended shading, as the reference builds it: N renormalised, T Gram-Schmidt
    against it, B = w cross(N, T) per pixel."""
    t = g.tangent if tangent is None else tangent
    s = np.where((g.sign if sign is None else sign) >= 0, 1.0, -1.0)[:, None]
    n = _unit(g.normal)
    t = _unit(t - n * np.sum(n * t, axis=1, keepdims=True))
    return _mix(g.texel, t, s * _cross(n, t), n)


def vertex_bitangent_frame(g: SampleGeometry) -> np.ndarray:
    """The bitangent w cross(N, T) made per vertex and interpolated; T, B and N each
    renormalised per pixel, not re-orthogonalised (three.js and glTF-Sample-Viewer with
    TANGENT)."""
    return _mix(g.texel, _unit(g.tangent), _unit(g.bitangent), _unit(g.normal))


def threejs_derivative_frame(g: SampleGeometry) -> np.ndarray:
    """three.js without TANGENT: `getTangentFrame(eye_pos, N, uv)`.

    With q0, q1 the screen derivatives of position and st0, st1 those of uv,
    T = cross(q1, N) st0.x + cross(N, q0) st1.x and B = cross(q1, N) st0.y + cross(N, q0)
    st1.y, both scaled by 1 / sqrt(max(|T|^2, |B|^2)). Inside a triangle position is affine
    in uv, q = a du + b dv with a = dP/du, b = dP/dv; substituting, the a-terms of T and the
    b-terms of B cancel and
        T = det(M) cross(b, N),   B = det(M) cross(N, a),
    M = d(uv)/d(screen). Its sign is the UV winding relative to the screen's (front faces:
    MikkTSpace's w) and its size cancels in the scale. So T is along grad u and B along
    grad v in the surface (Schueler's cotangent frame): MikkTSpace's dP/du, cross(N, T) on a
    conformal (rotated, uniformly scaled, or mirrored) layout; on a sheared layout T turns
    by the shear angle, on a stretched one the shorter of T, B shrinks by the stretch ratio.
    GLTFLoader reads glTF's top-left v and flips normalScale.y for such meshes, which
    undoes v's flip: the frame above is in OpenGL-convention UVs. The GPU's derivatives
    are finite differences over 2x2 pixels; on a triangle's plane they are exact.
    """
    n = _unit(g.normal)
    s = g.uv_sign[:, None]
    t = s * _cross(g.dp_dv, n)
    b = s * _cross(n, g.dp_du)
    scale = 1.0 / np.sqrt(
        np.maximum(np.maximum(np.sum(t * t, axis=1), np.sum(b * b, axis=1)), 1e-300)
    )
    return _mix(g.texel, t * scale[:, None], b * scale[:, None], n)


def sample_viewer_derivative_frame(g: SampleGeometry) -> np.ndarray:
    """glTF-Sample-Viewer without TANGENT: t_ = dP/du solved from the screen derivatives
    (exactly dP/du inside a triangle), t = normalize(t_ - N (N.t_)), b = cross(N, t): no
    handedness, so green reads upside down on mirrored islands."""
    n = _unit(g.normal)
    t = _unit(g.dp_du - n * np.sum(n * g.dp_du, axis=1, keepdims=True))
    return _mix(g.texel, t, _cross(n, t), n)


def _pixel_bitangent(g: SampleGeometry, t: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """MikkTSpace's own pixel shader (mikktspace.h): the *unnormalised* interpolated tangent
    and normal, B = sign cross(N, T) per pixel with the interpolated sign, only the sum
    normalised: normalize(x T + y B + z N)."""
    b = sign[:, None] * _cross(g.normal, t)
    return _unit(g.texel[:, :1] * t + g.texel[:, 1:2] * b + g.texel[:, 2:] * g.normal)


def pixel_bitangent_frame(g: SampleGeometry) -> np.ndarray:
    """The file's tangents, unnormalised interpolated T and N, B = w cross(N, T) per pixel
    (MikkTSpace's pixel shader; Unity URP)."""
    return _pixel_bitangent(g, g.tangent, g.sign)


def recomputed_pixel_bitangent_frame(g: SampleGeometry) -> np.ndarray:
    """MikkTSpace recomputed from the mesh, unnormalised interpolated T and N, B = sign
    cross(N, T) per pixel (Blender/Cycles, Unreal with its default recompute)."""
    return _pixel_bitangent(g, g.mikk_tangent, g.mikk_sign)


def unnormalised_vertex_bitangent_frame(g: SampleGeometry) -> np.ndarray:
    """The bitangent w cross(N, T) made per vertex; T, B and N interpolated and used as
    they are, only the sum normalised (Unity's built-in Standard shader)."""
    return _unit(g.texel[:, :1] * g.tangent + g.texel[:, 1:2] * g.bitangent
                 + g.texel[:, 2:] * g.normal)  # fmt: skip


def mikktspace_frame(g: SampleGeometry) -> np.ndarray:
    """MikkTSpace recomputed from the file's positions, normals and UVs, shaded as glTF
    intends: what an engine that ignores TANGENT and recomputes it shows."""
    return lab_frame(g, g.mikk_tangent, g.mikk_sign)


FRAME_LABELS = {
    lab_frame: "the reference's frame: Gram-Schmidt, B = w cross(N, T) per pixel",
    vertex_bitangent_frame: "B = w cross(N, T) per vertex, interpolated; T, B, N renormalised",
    threejs_derivative_frame: "screen-derivative frame, T ~ grad u, B ~ grad v per triangle",
    sample_viewer_derivative_frame: "T = dP/du per triangle, B = N x T, no handedness",
    pixel_bitangent_frame: "the file's T, B = w cross(N, T) per pixel, unnormalised",
    recomputed_pixel_bitangent_frame: "recomputed MikkTSpace, B = w cross(N, T) per pixel, "
    "unnormalised",
    unnormalised_vertex_bitangent_frame: "B = w cross(N, T) per vertex; T, B, N unnormalised",
    mikktspace_frame: "recomputed MikkTSpace, the reference's shading",
}
"""One line per frame, for reports."""


@dataclass(frozen=True)
class Renderer:
    """A renderer's tangent frame: `name` is what `--renderer` takes."""

    name: str
    description: str
    source: str
    mode: str | None = None  # a Mitsuba mode, evaluated by Mitsuba
    with_tangent: Callable | None = None  # numpy frame when the part has TANGENT
    without_tangent: Callable | None = None  # ... and when it has none
    recomputes_mikktspace: bool = False
    fix: str = "export the file with MikkTSpace tangents (TANGENT) and bake the map with them"
    """What the artist can do when this renderer shades an island visibly off."""

    def frame_for(self, has_tangent: bool) -> Callable | None:
        return self.with_tangent if has_tangent else self.without_tangent


THREE_SRC = (
    "mrdoob/three.js src/renderers/shaders/ShaderChunk: normal_vertex.glsl.js (vTangent, "
    "vBitangent = normalize(cross(vNormal, vTangent) * tangent.w)), normal_fragment_begin."
    "glsl.js (mat3(normalize(vTangent), normalize(vBitangent), normal)), "
    "normalmap_pars_fragment.glsl.js getTangentFrame (no TANGENT; 'Normal Mapping Without "
    "Precomputed Tangents', Schueler 2013); examples/jsm/loaders/GLTFLoader.js flips "
    "normalScale.y when geometry.attributes.tangent is undefined"
)
SAMPLE_VIEWER_SRC = (
    "KhronosGroup/glTF-Sample-Viewer source/Renderer/shaders/primitive.vert (v_TBN = "
    "mat3(tangentW, cross(normalW, tangentW) * a_tangent.w, normalW)) and material_info.glsl "
    "getNormalInfo (with TANGENT: normalize each column; without: t_ from dFdx/dFdy of "
    "v_Position and UV, t = normalize(t_ - ng dot(ng, t_)), b = cross(ng, t))"
)
RENDERERS: dict[str, Renderer] = {
    r.name: r
    for r in (
        Renderer(
            "mitsuba",
            "Mitsuba 3.9.1 normalmap: per-face s = dp/du projected on n, t = n x s, no "
            "handedness, TANGENT ignored",
            "mitsuba3 v3.9.1 src/bsdfs/normalmap.cpp, src/render/mesh.cpp (evaluated by "
            "Mitsuba itself)",
            mode="mitsuba",
            fix="Mitsuba's normalmap ignores TANGENT and has no handedness: un-mirror the UVs "
            "of those islands (mirrored ones read green inverted), or render them in mode tbn",
        ),
        Renderer(
            "tbn",
            "nmcompare's TBN shader in Mitsuba: the reference's tangents, Gram-Schmidt, "
            "B = w cross(N, T) per pixel",
            "nmcompare.modes.tbn TangentSpaceBSDF (evaluated by Mitsuba)",
            mode="tbn",
        ),
        Renderer(
            "threejs",
            "three.js: with TANGENT, the bitangent made per vertex and interpolated; "
            "without, a per-pixel frame from screen derivatives (T ~ grad u, B ~ grad v)",
            THREE_SRC,
            with_tangent=vertex_bitangent_frame,
            without_tangent=threejs_derivative_frame,
        ),
        Renderer(
            "gltf-sample-viewer",
            "glTF-Sample-Viewer: with TANGENT, the bitangent made per vertex and "
            "interpolated; without, T = dP/du per pixel and B = N x T with no handedness",
            SAMPLE_VIEWER_SRC,
            with_tangent=vertex_bitangent_frame,
            without_tangent=sample_viewer_derivative_frame,
            fix="add TANGENT (MikkTSpace) to the file: the viewer's fallback without it has no "
            "handedness, so mirrored islands read green inverted",
        ),
        Renderer(
            "blender",
            "Blender/Cycles: ignores TANGENT, MikkTSpace of its own mesh, unnormalised "
            "interpolated T and N, B = sign cross(N, T) per pixel",
            "KhronosGroup/glTF-Blender-IO addons/io_scene_gltf2/blender/imp/mesh.py (reads "
            "POSITION, NORMAL, TEXCOORD_n, COLOR_n, JOINTS/WEIGHTS, not TANGENT); "
            "blender/blender intern/cycles/blender/mesh.cpp mikk_compute_tangents and "
            "intern/cycles/kernel/svm/tex_coord.h svm_node_normal_map",
            with_tangent=recomputed_pixel_bitangent_frame,
            without_tangent=recomputed_pixel_bitangent_frame,
            recomputes_mikktspace=True,
            fix="this renderer recomputes MikkTSpace and ignores TANGENT: bake the map against "
            "MikkTSpace tangents (and export those as TANGENT)",
        ),
        Renderer(
            "unreal",
            "Unreal Engine with its default mesh build settings: TANGENT ignored and "
            "recomputed with MikkTSpace, B = w cross(N, T) per pixel, unnormalised",
            "dev.epicgames.com MeshBuildSettings (recompute_tangents, use_mikk_t_space, "
            "default True); AssembleTangentToWorld read in a third-party copy of Epic's "
            "shaders (secondary source)",
            with_tangent=recomputed_pixel_bitangent_frame,
            without_tangent=recomputed_pixel_bitangent_frame,
            recomputes_mikktspace=True,
            fix="this renderer recomputes MikkTSpace and ignores TANGENT: bake the map against "
            "MikkTSpace tangents (and export those as TANGENT)",
        ),
        Renderer(
            "unity-urp",
            "Unity URP Lit: the file's TANGENT, B = w cross(N, T) per pixel from the "
            "interpolated N and T; without TANGENT MikkTSpace is assumed",
            "Unity-Technologies/Graphics Packages/com.unity.render-pipelines.universal/"
            "Shaders/LitForwardPass.hlsl; without TANGENT: the ModelImporter default "
            "CalculateMikk (what a glTF importer such as glTFast does is not verified)",
            with_tangent=pixel_bitangent_frame,
            without_tangent=pixel_bitangent_frame,  # the reference's tangents: MikkTSpace
        ),
        Renderer(
            "unity-builtin",
            "Unity built-in Standard shader: the file's TANGENT, the bitangent made per "
            "vertex, T, B, N interpolated unnormalised; without TANGENT MikkTSpace assumed",
            "Unity built-in shaders CGIncludes/UnityStandardUtils.cginc "
            "CreateTangentToWorldPerVertex (read in a mirror of Unity's built-in shaders)",
            with_tangent=unnormalised_vertex_bitangent_frame,
            without_tangent=unnormalised_vertex_bitangent_frame,
        ),
        Renderer(
            "mikktspace",
            "any engine that ignores TANGENT and recomputes MikkTSpace, shaded as glTF "
            "intends (B = w cross(N, T) per pixel)",
            "glTF 2.0 specification, meshes (TANGENT; MikkTSpace when absent); "
            "mmikk/MikkTSpace (nmcompare.core.tangents)",
            with_tangent=mikktspace_frame,
            without_tangent=mikktspace_frame,
            recomputes_mikktspace=True,
            fix="engines that recompute MikkTSpace ignore TANGENT: bake the map against "
            "MikkTSpace tangents (and export those as TANGENT)",
        ),
    )
}
DEFAULT_RENDERERS = tuple(RENDERERS)


def parse_renderers(text: str) -> tuple[str, ...]:
    """`--renderer a,b` as names of `RENDERERS`, each once, at least one; a clear sentence
    (`UserError`) otherwise."""
    choices = ", ".join(RENDERERS)
    names = [n.strip() for n in text.split(",") if n.strip()]
    for name in names:
        if name not in RENDERERS:
            raise UserError(
                f"--renderer: unknown renderer '{name}'; use a comma-separated list of {choices}."
            )
        if names.count(name) > 1:
            raise UserError(f"--renderer lists '{name}' twice; each renderer may be listed once.")
    if not names:
        raise UserError(f"--renderer is empty; use a comma-separated list of {choices}.")
    return tuple(names)


# ------------------------------------------------------------------ results


@dataclass
class IslandResult:
    part: int
    island: int
    mirrored: bool
    samples: int  # compared samples
    skipped: int  # samples on faces without UV or world area, or an undefined reference
    mean: float
    p95: float
    p99: float
    max: float
    visibly_off: bool
    over: float = 0.0  # share of the compared samples over the threshold


@dataclass
class RendererResult:
    name: str
    description: str
    source: str
    frame: dict[str, str]  # part -> which of its frames applied
    islands: list[IslandResult]
    undefined: int = 0  # samples where the renderer's normal is NaN (counted as 180 degrees)

    @property
    def checked(self) -> list[IslandResult]:
        return [r for r in self.islands if r.samples]

    @property
    def worst(self) -> IslandResult | None:
        return max(self.checked, key=lambda r: r.p99, default=None)

    @property
    def visibly_off(self) -> bool:
        return any(r.visibly_off for r in self.islands)


@dataclass
class PartSampling:
    part: int
    triangles: int
    triangles_sampled: int  # triangles with at least one sample (all, by construction)
    samples: int
    centroid_samples: int
    islands: int
    map_size: tuple[int, int]  # (width, height) of the normal map
    strides: list[int]  # distinct sampling strides over its islands
    has_tangent: bool


@dataclass
class CompatReport:
    threshold_deg: float
    renderers: dict[str, RendererResult]
    parts: list[PartSampling]
    not_checked: list[int] = field(default_factory=list)  # parts without a normal map
    seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage, all parts

    def visibly_off(self, names=None) -> list[str]:
        """The renderers (of `names`, default all) that would render some island visibly off."""
        return [n for n in (names or self.renderers) if self.renderers[n].visibly_off]

    def to_json(self) -> dict:
        out = {
            "threshold_deg": self.threshold_deg,
            "criterion": "an island is visibly off when its p99 angle to the reference exceeds "
            "threshold_deg",
            "reference": "the file's TANGENT (MikkTSpace when absent), B = w cross(N, T) per "
            "pixel (glTF), the OpenGL raster's TBN shader at every covered texel centre",
            "statistics": "per texel sample (texture space), degrees",
            "parts": [asdict(p) for p in self.parts],
            "not_checked": self.not_checked,
            "seconds": self.seconds,
            "timings": self.timings,
            "renderers": {},
        }
        for name, r in self.renderers.items():
            worst = r.worst
            out["renderers"][name] = {
                "description": r.description,
                "source": r.source,
                "frame": r.frame,
                "visibly_off": r.visibly_off,
                "fix": RENDERERS[name].fix,
                "islands_visibly_off": sum(i.visibly_off for i in r.islands),
                "worst": asdict(worst) if worst else None,
                "undefined": r.undefined,
                "islands": [asdict(i) for i in r.islands],
            }
        return out


# ------------------------------------------------------------------ evaluation


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cross = np.linalg.norm(_cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


class _MitsubaPart:
    """One Mitsuba mesh of a part (positions, normals, UVs, tangent attributes as the
    renders use them) and each mode's Shading bound to it, built once."""

    def __init__(self, mi, config, obj):
        # The albedo plays no part in a mapped normal: a constant one spares packing a map.
        self.obj = dataclasses.replace(obj, albedo=np.full((1, 1, 3), 0.5, np.float32))
        self.mi, self.config = mi, config
        self.shape = mitsuba_mesh(mi, self.obj, mi.load_dict({"type": "diffuse"}))
        self.shadings = {}

    def shading(self, mode: str):
        if mode not in self.shadings:
            s = shading_for(self.mi, self.config, self.obj, mode)
            s.bind(self.shape)
            self.shadings[mode] = s
        return self.shadings[mode]

    def interaction(self, face, bary, points, face_normal):
        """Mitsuba's surface interaction at (face, bary): a `PreliminaryIntersection3f` handed
        to the mesh's own `compute_surface_interaction`, the ray arriving along
        -face_normal from one unit above `points` (so no below-surface policy triggers)."""
        import drjit as dr

        mi = self.mi
        n = len(face)
        pi = dr.zeros(mi.PreliminaryIntersection3f, n)
        pi.valid = dr.full(mi.Bool, True, n)  # Mitsuba 3.9 reads this, not t
        pi.t = dr.full(mi.Float, 1.0, n)
        pi.prim_index = mi.UInt32(np.asarray(face, np.uint32))
        pi.prim_uv = mi.Point2f(mi.Float(bary[:, 0]), mi.Float(bary[:, 1]))
        pi.shape = mi.ShapePtr(self.shape)
        o = (points + face_normal).astype(np.float32)
        d = (-face_normal).astype(np.float32)
        ray = mi.Ray3f(mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
                       mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))))  # fmt: skip
        return pi.compute_surface_interaction(ray, mi.RayFlags.All, pi.valid)

    def mapped_normals(self, mode, face, bary, points, face_normal) -> np.ndarray:
        """The mode's mapped normal (before its below-surface policy) at (face, bary)."""
        import drjit as dr

        si = self.interaction(face, bary, points, face_normal)
        value = self.shading(mode).mapped_normal(si, si.is_valid())
        dr.eval(value)
        return np.array(value, dtype=np.float64).T.reshape(len(face), 3)


def surface_points(obj, samples: UVSamples, sl: slice) -> tuple[np.ndarray, np.ndarray]:
    """(world point, unit face normal) of samples[sl], float64."""
    faces = np.asarray(obj.mesh.faces)
    f = faces[samples.face[sl]]
    p = np.asarray(obj.mesh.positions, np.float64)
    points = _interpolate(p, f, samples.bary[sl].astype(np.float64))
    ng = _unit(_cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]))
    return points, ng


def _geometry(obj, samples, sl, face_terms, mikk) -> SampleGeometry:
    faces = np.asarray(obj.mesh.faces)
    face = samples.face[sl]
    f = faces[face]
    bary = samples.bary[sl].astype(np.float64)
    n_v = _unit(np.asarray(obj.mesh.normals, np.float64))
    t_v = _unit(np.asarray(obj.tangents[:, :3], np.float64))
    w_v = np.asarray(obj.tangents[:, 3], np.float64)
    geometry = SampleGeometry(
        normal=_interpolate(n_v, f, bary),
        tangent=_interpolate(t_v, f, bary),
        bitangent=_interpolate(w_v[:, None] * _cross(n_v, t_v), f, bary),
        sign=_interpolate(w_v[:, None], f, bary)[:, 0],
        dp_du=face_terms[0][face],
        dp_dv=face_terms[1][face],
        uv_sign=face_terms[2][face],
        texel=_unit(samples.texel_normal[sl].astype(np.float64)),
    )
    if mikk is not None:  # per corner (F, 3, 4)
        b1, b2 = bary[:, :1], bary[:, 1:]
        c = mikk[face].astype(np.float64)
        value = (1.0 - b1 - b2) * c[:, 0] + b1 * c[:, 1] + b2 * c[:, 2]
        geometry.mikk_tangent, geometry.mikk_sign = value[:, :3], value[:, 3]
    return geometry


def _stats(part, island, mirrored, angles, skipped, threshold) -> IslandResult:
    if angles.size == 0:
        return IslandResult(part, island, mirrored, 0, skipped, 0.0, 0.0, 0.0, 0.0, False)
    p95, p99 = np.percentile(angles, [95, 99])
    return IslandResult(
        part, island, mirrored, int(angles.size), skipped, float(angles.mean()), float(p95),
        float(p99), float(angles.max()), bool(p99 > threshold), float((angles > threshold).mean()),
    )  # fmt: skip


def check_compat(
    config,
    objects,
    renderers=DEFAULT_RENDERERS,
    threshold: float = VISIBLE_DEG,
    islands: list | None = None,
    max_samples: int = MAX_SAMPLES,
) -> CompatReport:
    """Renderer compatibility of prepared `objects` (`scene.prepare.prepare_objects(config)`), one
    row per (renderer, part, island); see the module docstring. A part has TANGENT when its
    config object says `tangents: supplied`. `islands`: `checks.validate.uv_islands` per object when
    the caller has them."""
    start = time.perf_counter()
    unknown = [r for r in renderers if r not in RENDERERS]
    if unknown:
        raise ValueError(f"unknown renderer(s) {unknown}; known: {', '.join(RENDERERS)}")
    chosen = [RENDERERS[r] for r in renderers]
    mi = load_mitsuba(config.scene.render.variant) if any(r.mode for r in chosen) else None
    results = {r.name: RendererResult(r.name, r.description, r.source, {}, []) for r in chosen}
    report = CompatReport(threshold, results, [])
    clock = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        report.timings[stage] = report.timings.get(stage, 0.0) + now - clock
        clock = now

    lap("setup")
    with shared_targets():  # the parts of one map share its GL texture and the targets
        _check_parts(config, objects, chosen, threshold, islands, max_samples, mi, report, lap)
    report.seconds = time.perf_counter() - start
    return report


def _check_parts(config, objects, chosen, threshold, islands, max_samples, mi, report, lap):
    """`check_compat`'s rows, part by part. The Mitsuba modes evaluate each part on the mesh
    of its shading group (`scene.groups`: the parts that shade alike, one mesh and one BSDF
    per mode, built and bound once), at the part's triangles there."""
    results = report.renderers
    groups = group_objects(objects) if mi is not None else []
    group_of = {int(m): (g, int(group.face_starts[j])) for g, group in enumerate(groups)
                for j, m in enumerate(group.members)}  # fmt: skip
    meshes: dict[int, _MitsubaPart] = {}  # while a group has parts to come
    left = {g: sum(objects[int(m)].normal_map is not None for m in group.members)
            for g, group in enumerate(groups)}  # fmt: skip
    for k, obj in enumerate(objects):
        if obj.normal_map is None:
            report.not_checked.append(obj.index)
            continue
        has_tangent = config.scene.objects[obj.index].tangents == "supplied"
        samples = rasterize_uv(part_object(obj), None if islands is None else islands[k],
                               max_samples=max_samples)  # fmt: skip
        lap("uv raster")
        m = obj.mesh
        report.parts.append(
            PartSampling(
                part=obj.index,
                triangles=len(m.faces),
                triangles_sampled=int(np.unique(samples.face).size),
                samples=len(samples),
                centroid_samples=int(samples.centroid.sum()),
                islands=len(samples.islands),
                map_size=(samples.width, samples.height),
                strides=sorted({isl.stride for isl in samples.islands}),
                has_tangent=has_tangent,
            )
        )
        face_terms = _face_derivatives(m.positions, m.uvs, m.faces)
        mikk = None
        if any(r.recomputes_mikktspace for r in chosen):
            mikk = obj.tangents[m.faces] if not has_tangent else _mikktspace(m)
        lap("geometry")
        part, first_face = None, 0
        if mi is not None:
            g, first_face = group_of[k]
            if g not in meshes:
                meshes[g] = _MitsubaPart(mi, config, groups[g].merged(objects))
            part = meshes[g]
            left[g] -= 1
            if left[g] == 0:  # its last part: freed when this one is done
                del meshes[g]
        lap("mitsuba setup")
        angles = {r.name: np.empty(len(samples), np.float32) for r in chosen}
        usable = np.empty(len(samples), bool)
        for begin in range(0, len(samples), CHUNK):
            sl = slice(begin, min(begin + CHUNK, len(samples)))
            reference = samples.normal[sl].astype(np.float64)
            usable[sl] = (face_terms[2][samples.face[sl]] != 0) & np.isfinite(reference).all(1)
            geometry = where = None
            lap("geometry")
            for r in chosen:
                if r.mode is not None:
                    if where is None:
                        where = surface_points(obj, samples, sl)
                    points, ng = where
                    normal = part.mapped_normals(
                        r.mode, samples.face[sl] + first_face, samples.bary[sl], points, ng
                    )
                else:
                    if geometry is None:
                        geometry = _geometry(obj, samples, sl, face_terms, mikk)
                        lap("geometry")
                    normal = r.frame_for(has_tangent)(geometry)
                a = _angles(normal, reference)
                bad = ~np.isfinite(normal).all(axis=1)
                a[bad] = 180.0
                results[r.name].undefined += int((bad & usable[sl]).sum())
                angles[r.name][sl] = a
                lap(f"mitsuba {r.mode}" if r.mode else "numpy frames")
        for r in chosen:
            results[r.name].frame[str(obj.index)] = (
                f"Mitsuba mode {r.mode}"
                if r.mode
                else ("with TANGENT: " if has_tangent else "without TANGENT: ")
                + FRAME_LABELS[r.frame_for(has_tangent)]
            )
            for isl in samples.islands:
                sl = slice(isl.start, isl.stop)
                ok = usable[sl]
                results[r.name].islands.append(
                    _stats(obj.index, isl.island, isl.mirrored, angles[r.name][sl][ok],
                           int((~ok).sum()), threshold)
                )  # fmt: skip
        lap("statistics")


def _mikktspace(mesh) -> np.ndarray:
    """MikkTSpace per corner (F, 3, 4) from the mesh's own positions, normals and UVs."""
    return compute_tangents(mesh.positions, mesh.normals, mesh.uvs, mesh.faces, "mikktspace")
