"""A rasterized reference, pixel-aligned with Mitsuba's `perspective` sensor.

Real OpenGL (3.3 core; Mesa llvmpipe through a headless EGL context from moderngl) draws
the scene with the lab's TBN shaders and writes float32 render targets: the normal-mapped
world shading normal, tangent, UV, world position, flat geometric normal, albedo, a
direct-lit Lambert image, object and triangle ids and a coverage mask. Every array that
`rasterize` returns has row 0 at the TOP of the image, like Mitsuba's film.

Camera (matches Mitsuba's `perspective` sensor with `fov_axis='x'`)
    Mitsuba's `look_at(origin, target, up)` builds dir = normalize(target - origin),
    left = normalize(cross(up, dir)), new_up = cross(dir, left), and its sensor maps camera
    +x (left) to image x decreasing and camera +y to image up. So image x runs along
    right = -left = normalize(cross(dir, up)) and image y (downward) along -new_up: the
    OpenGL `gluLookAt` view. The field of view is along x: tan(fov_x / 2) is the half-width
    of the image at unit distance, the half-height is that over aspect = width / height.
    Mitsuba's pixel (i, j) (column i, row j from the top) is sampled through
    ((i + 0.5) / width, (j + 0.5) / height) with a `stratified` sampler (1 spp, no jitter) and
    a `box` filter; OpenGL rasterizes at window pixel centres (i + 0.5, y + 0.5) with y from
    the bottom, so the only step is flipping rows on readback. Near and far clip planes are
    planes of constant camera depth in both (Mitsuba starts each ray on the near plane).

Texture origin (the ONE place it is handled)
    Images are uploaded exactly as stored (numpy row 0 = top of the picture = the first row
    OpenGL receives = texture t in [0, 1/H)). The vertex shader receives, besides the
    OpenGL-convention UV (written to the `uv` output), the Mitsuba bitmap coordinates
    st = conventions.uv_to_mitsuba(uv) = (u, 1 - v), computed per vertex on the CPU in
    float64 and rounded to float32, which is exactly what Mitsuba's mesh stores as
    `vertex_texcoords`; the fragment shader looks the texture up at the interpolated st.
    Lookups are done by hand with `texelFetch`, reproducing Dr.Jit's texture (what
    Mitsuba's `bitmap` uses) operation for operation, instead of trusting the GL sampler
    (llvmpipe may quantise bilinear weights):
      nearest:  texel floor(st * res), wrapped with integer repeat;
      bilinear: p = st * res - 0.5, texels floor(p) + {0, 1} wrapped with repeat, weights
                w1 = p - floor(p), w0 = 1 - w1 (texel centres at (i + 0.5) / res).
    So with `nearest` the raster fetches the same texel as Mitsuba for the same surface point
    (up to float rounding when the point lies within ~1e-6 texel of a texel edge).

Tangent frame
    The vertex shader follows the lab: T = normalize(model * T), N = normalize(normal_matrix
    * N) (normal_matrix = inverse transpose of model; both are identity here because meshes
    are given in world space, but the uniforms are kept, as in the lab), and forms
    B = sign * cross(N, T) from the handedness sign w (the lab's `B = cross(T, N)` equals
    -cross(N, T) and drops w, i.e. it is wrong on mirrored UV islands). The interpolated T,
    B, N are no longer orthonormal, so the fragment shader re-normalises N, re-orthogonalises
    T against it (Gram–Schmidt: T = normalize(T - N (N.T))) and rebuilds B = sign * cross(N, T)
    per fragment before computing normal = normalize(TBN * normalize(rgb * 2 - 1)). The sign
    is interpolated and thresholded at 0 (w is constant over a triangle in a valid mesh).
    Normal-map texels must already be in the OpenGL green convention
    (`conventions.adjust_encoded_normals`).

Lighting (`direct`)
    Lambert: albedo / pi * sum over lights of E * max(0, n.l), with n the normal-mapped
    shading normal. Point light: E = I / d^2, l toward the light; directional light:
    E = irradiance, l = -direction. No shadow rays; a light contributes 0 where the
    geometric normal faces away from it (ng.l <= 0), which is exactly the self-shadowing of
    a convex closed object that a path tracer sees. The view side is not tested (Mitsuba's
    one-sided `diffuse` is black seen from behind; the raster is not).

Precision: attributes are interpolated perspective-correctly in float32 from float32
vertex data. Ids are carried in float32 render targets (exact below 2^24). The depth
buffer is 24-bit with Mitsuba's near/far (0.01 / 1e4): fine for separating surfaces more
than ~1e-4 apart at a few units from the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nmcompare.core.backend import load_mitsuba
from nmcompare.core.conventions import uv_to_mitsuba

FILTERS = ("bilinear", "nearest")
MAX_LIGHTS = 16
_MAX_EXACT_ID = 2**24 - 2

# ---------------------------------------------------------------------------------------
# Scene description
# ---------------------------------------------------------------------------------------


@dataclass
class RasterCamera:
    """Mitsuba's `perspective` sensor: to_world = look_at(origin, target, up), fov along x."""

    origin: tuple | np.ndarray
    target: tuple | np.ndarray
    up: tuple | np.ndarray
    fov_x: float  # degrees, Mitsuba `fov` with `fov_axis: x`
    width: int
    height: int
    near: float = 0.01  # Mitsuba `near_clip`
    far: float = 1e4  # Mitsuba `far_clip`

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) unit vectors in world space: image x, image up, view direction."""
        o = np.asarray(self.origin, np.float64)
        d = np.asarray(self.target, np.float64) - o
        d /= np.linalg.norm(d)
        left = np.cross(np.asarray(self.up, np.float64), d)
        left /= np.linalg.norm(left)
        new_up = np.cross(d, left)
        return -left, new_up, d

    def view_matrix(self) -> np.ndarray:
        """World to OpenGL eye space (x right, y up, looking down -z), float64 4x4."""
        right, up, fwd = self.frame()
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = right, up, -fwd
        m[:3, 3] = -m[:3, :3] @ np.asarray(self.origin, np.float64)
        return m

    def projection_matrix(self) -> np.ndarray:
        """OpenGL clip-space projection with the x field of view, float64 4x4."""
        sx = 1.0 / np.tan(np.radians(self.fov_x) / 2.0)
        sy = sx * self.width / self.height
        n, f = float(self.near), float(self.far)
        return np.array(
            [
                [sx, 0.0, 0.0, 0.0],
                [0.0, sy, 0.0, 0.0],
                [0.0, 0.0, (f + n) / (n - f), 2.0 * f * n / (n - f)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )

    def world_to_pixel(self, points: np.ndarray) -> np.ndarray:
        """Continuous film coordinates (x right, y down, pixel centres at .5) of world points."""
        right, up, fwd = self.frame()
        rel = np.asarray(points, np.float64) - np.asarray(self.origin, np.float64)
        z = rel @ fwd
        half_w = np.tan(np.radians(self.fov_x) / 2.0)
        half_h = half_w * self.height / self.width
        x = (rel @ right / z / half_w + 1.0) * 0.5 * self.width
        y = (1.0 - rel @ up / z / half_h) * 0.5 * self.height
        return np.stack([x, y], axis=-1)

    def to_mitsuba(self) -> dict:
        """The equivalent Mitsuba sensor dict (film and sampler left to the caller)."""

        mi = load_mitsuba()
        return {
            "type": "perspective",
            "fov": float(self.fov_x),
            "fov_axis": "x",
            "near_clip": float(self.near),
            "far_clip": float(self.far),
            "to_world": mi.ScalarTransform4f().look_at(
                origin=[float(x) for x in self.origin],
                target=[float(x) for x in self.target],
                up=[float(x) for x in self.up],
            ),
        }


def _constant(value) -> np.ndarray:
    return np.asarray(value, np.float32).reshape(1, 1, 3)


@dataclass
class RasterObject:
    """A triangle mesh in world space with its albedo and normal map.

    positions (V,3), normals (V,3), uvs (V,2) in the OpenGL convention (bottom-left origin),
    tangents (V,4) = (T.xyz, w) with w = +-1 and B = w * cross(N, T), faces (F,3) indices.
    albedo: (H,W,3) linear float, row 0 = top of the image (1x1 for a constant).
    normal_map: (H,W,3) encoded OpenGL-convention texels, decoded as 2*rgb-1, row 0 = top.
    filter: texture filter for both images, "bilinear" or "nearest"; wrap is repeat (Mitsuba's
    bitmap defaults).
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    tangents: np.ndarray
    faces: np.ndarray
    albedo: np.ndarray = field(default_factory=lambda: _constant((0.5, 0.5, 0.5)))
    normal_map: np.ndarray = field(default_factory=lambda: _constant((0.5, 0.5, 1.0)))
    filter: str = "bilinear"
    vertex_data: np.ndarray | None = None
    """`vertex_data(self)` when the caller keeps it (several views of one mesh), else None."""


@dataclass
class PointLight:
    """Mitsuba `point`: irradiance I / d^2 toward `position`."""

    position: tuple | np.ndarray
    intensity: tuple | np.ndarray


@dataclass
class DirectionalLight:
    """Mitsuba `directional`: light travels along `direction` with `irradiance`."""

    direction: tuple | np.ndarray
    irradiance: tuple | np.ndarray


@dataclass
class RasterResult:
    """Render targets, numpy, row 0 = top of the image; background pixels are 0 / -1 / False.

    normal (H,W,3): normal-mapped world shading normal (unit).
    vertex_normal (H,W,3): interpolated vertex normal, normalised (no normal map).
    tangent (H,W,4): Gram–Schmidt tangent used in the TBN (xyz, unit) and sign w (+-1).
    uv (H,W,2): OpenGL-convention UV.
    position (H,W,3): world position.
    distance (H,W): distance from the camera origin to the point. (Mitsuba's `depth` AOV is
        smaller: its camera rays start on the near plane, so it reports
        distance - near * distance / z, z the depth along the view axis.)
    geo_normal (H,W,3): flat face normal normalize(cross(p1 - p0, p2 - p0)).
    albedo (H,W,3): albedo texel(s) fetched with the object's filter.
    direct (H,W,3): direct-lit Lambert image (see module docstring).
    object_id (H,W) int32: index into `objects`, -1 for background.
    prim_id (H,W) int32: triangle index within the object, -1 for background.
    mask (H,W) bool: pixel centre covered.
    """

    normal: np.ndarray
    vertex_normal: np.ndarray
    tangent: np.ndarray
    uv: np.ndarray
    position: np.ndarray
    distance: np.ndarray
    geo_normal: np.ndarray
    albedo: np.ndarray
    direct: np.ndarray
    object_id: np.ndarray
    prim_id: np.ndarray
    mask: np.ndarray


# ---------------------------------------------------------------------------------------
# Shaders
# ---------------------------------------------------------------------------------------

_VERTEX_SHADER = """
#version 330 core
uniform mat4 model;          // object to world (identity: meshes come in world space)
uniform mat3 normal_matrix;  // inverse transpose of mat3(model)
uniform mat4 view_proj;      // world to clip

in vec3 in_position;
in vec3 in_normal;
in vec4 in_tangent;          // xyz + handedness sign w
in vec2 in_uv;               // OpenGL convention, for the uv output only
in vec2 in_st;               // Mitsuba bitmap coordinates (u, 1 - v): texture lookups
in vec3 in_face_normal;      // geometric normal of the triangle (same at its 3 corners)

out vec3 v_pos;
out vec3 v_T;
out vec3 v_B;
out vec3 v_N;
out float v_sign;
out vec2 v_uv;
out vec2 v_st;
flat out vec3 v_ng;

void main() {
    vec4 world = model * vec4(in_position, 1.0);
    v_pos = world.xyz;
    // As in the lab: tangent and normal to world space, then the bitangent.
    vec3 T = normalize(vec3(model * vec4(in_tangent.xyz, 0.0)));
    vec3 N = normalize(normal_matrix * in_normal);
    // The lab writes B = cross(T, N) = -cross(N, T): that drops the handedness w and is
    // wrong on mirrored UV islands. MikkTSpace / glTF: B = w * cross(N, T).
    vec3 B = in_tangent.w * cross(N, T);
    v_T = T;
    v_B = B;  // interpolated for reference; the fragment shader rebuilds B (see there)
    v_N = N;
    v_sign = in_tangent.w;
    v_uv = in_uv;
    v_st = in_st;
    v_ng = normalize(normal_matrix * in_face_normal);
    gl_Position = view_proj * world;
}
"""

_FRAGMENT_SHADER = """
#version 330 core
#define MAX_LIGHTS @MAX_LIGHTS@
uniform sampler2D albedo_tex;
uniform sampler2D normal_tex;
uniform int filter_mode;      // 0 nearest, 1 bilinear
uniform float object_id;
uniform vec3 camera_origin;
uniform int num_lights;
uniform vec4 light_pos[MAX_LIGHTS];  // w = 1: point light position; w = 0: travel direction
uniform vec3 light_val[MAX_LIGHTS];  // intensity (point) or irradiance (directional)

in vec3 v_pos;
in vec3 v_T;
in vec3 v_B;
in vec3 v_N;
in float v_sign;
in vec2 v_uv;
in vec2 v_st;
flat in vec3 v_ng;

layout(location = 0) out vec4 out_normal;
layout(location = 1) out vec4 out_tangent;
layout(location = 2) out vec4 out_uv_ids;
layout(location = 3) out vec4 out_position;
layout(location = 4) out vec4 out_geo_normal;
layout(location = 5) out vec4 out_albedo;
layout(location = 6) out vec4 out_direct;
layout(location = 7) out vec4 out_vertex_normal;

// Integer repeat, as Dr.Jit's WrapMode::Repeat (GLSL % is undefined for negatives).
int wrap1(int p, int n) {
    if (p >= 0) return p % n;
    int q = (-p) % n;
    return q == 0 ? 0 : n - q;
}

ivec2 wrap(ivec2 p, ivec2 n) { return ivec2(wrap1(p.x, n.x), wrap1(p.y, n.y)); }

// Mitsuba's bitmap lookup (Dr.Jit texture eval_nonaccel), st with row 0 = first image row.
vec3 lookup(sampler2D tex, vec2 st) {
    ivec2 res = textureSize(tex, 0);
    vec2 resf = vec2(res);
    if (filter_mode == 0) {
        ivec2 p = wrap(ivec2(floor(st * resf)), res);
        return texelFetch(tex, p, 0).rgb;
    }
    vec2 p = st * resf - 0.5;
    vec2 pf = floor(p);
    ivec2 i0 = ivec2(pf);
    vec2 w1 = p - pf;
    vec2 w0 = 1.0 - w1;
    vec3 f00 = texelFetch(tex, wrap(i0, res), 0).rgb;
    vec3 f10 = texelFetch(tex, wrap(i0 + ivec2(1, 0), res), 0).rgb;
    vec3 f01 = texelFetch(tex, wrap(i0 + ivec2(0, 1), res), 0).rgb;
    vec3 f11 = texelFetch(tex, wrap(i0 + ivec2(1, 1), res), 0).rgb;
    vec3 acc = f00 * (w0.x * w0.y);
    acc = f10 * (w1.x * w0.y) + acc;
    acc = f01 * (w0.x * w1.y) + acc;
    acc = f11 * (w1.x * w1.y) + acc;
    return acc;
}

void main() {
    // Per-fragment orthonormal TBN: interpolation de-normalises N and T and breaks their
    // orthogonality, so N is renormalised, T re-orthogonalised against N (Gram-Schmidt)
    // and B rebuilt with the handedness sign.
    vec3 N = normalize(v_N);
    vec3 T = normalize(v_T - N * dot(N, v_T));
    float s = v_sign >= 0.0 ? 1.0 : -1.0;
    vec3 B = s * cross(N, T);
    mat3 TBN = mat3(T, B, N);

    // The lab's decode; texels are already OpenGL-green convention.
    vec3 n_ts = normalize(lookup(normal_tex, v_st) * 2.0 - 1.0);
    vec3 n = normalize(TBN * n_ts);

    vec3 albedo = lookup(albedo_tex, v_st);
    vec3 ng = normalize(v_ng);
    vec3 irr = vec3(0.0);
    for (int k = 0; k < num_lights; ++k) {
        vec3 l;
        vec3 E;
        if (light_pos[k].w > 0.5) {
            vec3 d = light_pos[k].xyz - v_pos;
            float d2 = dot(d, d);
            l = d * inversesqrt(d2);
            E = light_val[k] / d2;
        } else {
            l = -normalize(light_pos[k].xyz);
            E = light_val[k];
        }
        if (dot(ng, l) > 0.0)
            irr += E * max(0.0, dot(n, l));
    }

    out_normal = vec4(n, 1.0);
    out_tangent = vec4(T, s);
    out_uv_ids = vec4(v_uv, object_id + 1.0, float(gl_PrimitiveID) + 1.0);
    out_position = vec4(v_pos, length(v_pos - camera_origin));
    out_geo_normal = vec4(ng, 1.0);
    out_albedo = vec4(albedo, 1.0);
    out_direct = vec4(albedo * (1.0 / 3.14159265358979323846) * irr, 1.0);
    out_vertex_normal = vec4(N, 1.0);
}
""".replace("@MAX_LIGHTS@", str(MAX_LIGHTS))

_N_TARGETS = 8

# ---------------------------------------------------------------------------------------
# OpenGL context (one per process, created on first use)
# ---------------------------------------------------------------------------------------

_GL: dict = {}


def gl_context():
    """The process-wide moderngl context (headless EGL) and the compiled program."""
    if "ctx" not in _GL:
        import moderngl

        ctx = moderngl.create_standalone_context(backend="egl", require=330)
        program = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        _GL["ctx"], _GL["program"] = ctx, program
    return _GL["ctx"], _GL["program"]


def _mat_bytes(m: np.ndarray) -> bytes:
    """Row-major numpy matrix to the column-major float32 bytes GLSL expects."""
    return np.ascontiguousarray(np.asarray(m, np.float64).T, dtype=np.float32).tobytes()


def _image(img, name: str) -> np.ndarray:
    a = np.asarray(img, np.float32)
    if a.ndim == 1 and a.shape[0] == 3:
        a = a.reshape(1, 1, 3)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {a.shape}")
    return np.ascontiguousarray(a)


def vertex_data(obj: RasterObject) -> np.ndarray:
    """The vertex buffer `rasterize` draws for `obj` (camera-independent, so views of one
    mesh can share it)."""
    return obj.vertex_data if obj.vertex_data is not None else _vertex_data(obj)


def _vertex_data(obj: RasterObject) -> np.ndarray:
    """Un-indexed per-corner attributes, (3F, 17) float32: the layout of `_ATTRIBUTES`."""
    pos = np.asarray(obj.positions, np.float64)
    nrm = np.asarray(obj.normals, np.float64)
    uv = np.asarray(obj.uvs, np.float64)
    tan = np.asarray(obj.tangents, np.float64)
    faces = np.asarray(obj.faces)
    v = pos.shape[0]
    if pos.shape != (v, 3) or nrm.shape != (v, 3) or uv.shape != (v, 2) or tan.shape != (v, 4):
        raise ValueError(
            "positions, normals, uvs, tangents must be (V,3), (V,3), (V,2), (V,4); got "
            f"{pos.shape}, {nrm.shape}, {uv.shape}, {tan.shape}"
        )
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an integer (F, 3) array, got {faces.shape} {faces.dtype}")
    if faces.size and (faces.min() < 0 or faces.max() >= v):
        raise ValueError("faces index vertices out of range")
    if faces.shape[0] > _MAX_EXACT_ID:
        raise ValueError(f"at most {_MAX_EXACT_ID} triangles per object")
    if obj.filter not in FILTERS:
        raise ValueError(f"filter must be one of {FILTERS}, got {obj.filter!r}")
    p = pos[faces]  # (F, 3, 3)
    ng = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ng /= np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-300)
    idx = faces.reshape(-1)
    st = uv_to_mitsuba(uv).astype(np.float32)  # the same float32 values Mitsuba stores
    cols = [
        pos[idx],
        nrm[idx],
        tan[idx],
        uv[idx],
        st[idx].astype(np.float64),
        np.repeat(ng, 3, axis=0),
    ]
    return np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float32)


_ATTRIBUTES = (
    "3f 3f 4f 2f 2f 3f",
    "in_position",
    "in_normal",
    "in_tangent",
    "in_uv",
    "in_st",
    "in_face_normal",
)


def _lights_uniforms(lights) -> tuple[np.ndarray, np.ndarray]:
    lights = list(lights)
    if len(lights) > MAX_LIGHTS:
        raise ValueError(f"at most {MAX_LIGHTS} lights")
    pos = np.zeros((MAX_LIGHTS, 4), np.float32)
    val = np.zeros((MAX_LIGHTS, 3), np.float32)
    for k, light in enumerate(lights):
        if isinstance(light, PointLight):
            pos[k, :3], pos[k, 3] = np.asarray(light.position, np.float64), 1.0
            val[k] = np.asarray(light.intensity, np.float64)
        elif isinstance(light, DirectionalLight):
            d = np.asarray(light.direction, np.float64)
            pos[k, :3] = d / np.linalg.norm(d)
            val[k] = np.asarray(light.irradiance, np.float64)
        else:
            raise TypeError(f"unknown light type {type(light).__name__}")
    return pos, val


def rasterize(camera: RasterCamera, objects, lights=()) -> RasterResult:
    """Draw `objects` through `camera` with OpenGL; arrays pixel-aligned with Mitsuba's film."""
    ctx, prog = gl_context()
    import moderngl

    lights = list(lights)
    w, h = int(camera.width), int(camera.height)
    if w < 1 or h < 1:
        raise ValueError("camera width and height must be positive")
    light_pos, light_val = _lights_uniforms(lights)
    view_proj = camera.projection_matrix() @ camera.view_matrix()

    prog["model"].write(_mat_bytes(np.eye(4)))
    prog["normal_matrix"].write(_mat_bytes(np.eye(3)))
    prog["view_proj"].write(_mat_bytes(view_proj))
    prog["camera_origin"].value = tuple(float(x) for x in camera.origin)
    prog["num_lights"].value = len(lights)
    prog["light_pos"].write(light_pos.tobytes())
    prog["light_val"].write(light_val.tobytes())
    prog["albedo_tex"].value = 0
    prog["normal_tex"].value = 1

    owned = []  # every GL object made here, released at the end
    try:
        targets = [ctx.texture((w, h), 4, dtype="f4") for _ in range(_N_TARGETS)]
        owned += targets
        depth = ctx.depth_renderbuffer((w, h))
        owned.append(depth)
        fbo = ctx.framebuffer(color_attachments=targets, depth_attachment=depth)
        owned.append(fbo)
        fbo.use()
        ctx.viewport = (0, 0, w, h)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)

        uploaded = {}  # id(texels) -> texture: parts sharing an image upload it once
        for oid, obj in enumerate(objects):
            data = vertex_data(obj)
            if data.shape[0] == 0:
                continue
            textures = []
            for img, name in ((obj.albedo, "albedo"), (obj.normal_map, "normal_map")):
                if img is not None and id(img) in uploaded:
                    textures.append(uploaded[id(img)])
                    continue
                a = _image(img, name)
                tex = ctx.texture((a.shape[1], a.shape[0]), 3, data=a, dtype="f4")
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)  # unused: texelFetch
                textures.append(tex)
                owned.append(tex)
                if img is not None:
                    uploaded[id(img)] = tex
            textures[0].use(location=0)
            textures[1].use(location=1)
            prog["filter_mode"].value = 0 if obj.filter == "nearest" else 1
            prog["object_id"].value = float(oid)
            vbo = ctx.buffer(data)
            owned.append(vbo)
            vao = ctx.vertex_array(prog, [(vbo, *_ATTRIBUTES)])
            owned.append(vao)
            vao.render(moderngl.TRIANGLES)

        def read(i: int) -> np.ndarray:
            raw = fbo.read(components=4, attachment=i, dtype="f4")
            return np.frombuffer(raw, np.float32).reshape(h, w, 4)[::-1].copy()

        rt = [read(i) for i in range(_N_TARGETS)]
    finally:
        for obj in reversed(owned):
            obj.release()

    ids = rt[2][..., 2:4]
    mask = ids[..., 0] > 0.5
    return RasterResult(
        normal=rt[0][..., :3],
        vertex_normal=rt[7][..., :3],
        tangent=rt[1],
        uv=rt[2][..., :2].copy(),
        position=rt[3][..., :3],
        distance=rt[3][..., 3].copy(),
        geo_normal=rt[4][..., :3],
        albedo=rt[5][..., :3],
        direct=rt[6][..., :3],
        object_id=np.rint(ids[..., 0]).astype(np.int32) - 1,
        prim_id=np.where(mask, np.rint(ids[..., 1]).astype(np.int32) - 1, -1).astype(np.int32),
        mask=mask,
    )
