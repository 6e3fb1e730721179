"""White furnace: where each shading mode gains or loses energy.

An albedo-1 cube inside a uniform environment of radiance 1, seen from `scenes/cube.yaml`'s
camera. Every path that leaves the cube carries radiance 1, so a pixel's value is the
mean weight of the BSDF's sampled paths: exactly 1 for a BSDF that conserves energy.

Full depth on a lone convex object is one bounce: a direction with dot(n_g, w) > 0 leaves
the cube and never returns (`nmcompare.plan`), one with dot(n_g, w) <= 0 enters the cube,
whose one-sided diffuse inside is black. So the estimator here (`FurnaceIntegrator`) is
BSDF sampling alone, no MIS: it is unbiased for every mode, `microfacet` included, whose
`eval` (what MIS and light sampling use) misses its longer walks. Mitsuba's `path` with
MIS shows that gap (`path_mean`).

Expected values (`expected_pixel`), per pixel, from the mode's shading normal n (after
its below-surface policy) at the pixel centre, with cos(theta) = n . n_g:

- `flat`, `microfacet`: 1.
- `tbn`, `no_tangent`, `mitsuba` (no shadowing): a cosine lobe around n cut at the
  geometric surface: (1 + cos theta) / 2. The view enters only through the policy:
  `tbn` bends n toward a grazing viewer, Mitsuba flips the tilt of a normal facing away.
- `mitsuba` with `use_shadowing_function`: the cut lobe weighted by Conty Estevez et al.'s
  G(w) = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta_w)), alpha^2 = min(0.125 tan^2 theta, 1),
  theta_w the angle between w and n_g (measured: the angle to n gives 0.667 where
  Mitsuba renders 0.567 at a 60 degree tilt), integrated numerically (`cut_lobe_albedo`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import yaml

from .backend import load_mitsuba
from .config import parse_config
from .conventions import encode_normals

TILT_DEG = 60.0
CUBE_NORMAL = "res/texture/cube_normal.png"


def furnace_config(normal_map, width: int = 64, spp: int = 16, shadowing: bool = False):
    """The furnace scene: the lab's cube and camera, albedo 1, constant radiance 1."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    if isinstance(normal_map, str):
        normal_map = str(root / normal_map)
    scene = {
        "name": "furnace",
        "camera": {"origin": [3.0, 2.5, 4.0], "target": [0, 0, 0], "fov": 40},
        "render": {"spp": spp, "max_depth": 64},
        "objects": [{"mesh": "cube", "albedo": [1.0, 1.0, 1.0], "normal_map": normal_map}],
        "lights": [{"type": "constant", "radiance": [1.0, 1.0, 1.0]}],
        "mitsuba": {"use_shadowing_function": shadowing},
    }
    config = parse_config(yaml.safe_dump(scene), root / "scenes" / "furnace.yaml")
    config.scene.camera.width = config.scene.camera.height = width
    return config


def tilt_texel(theta_deg: float = TILT_DEG) -> list[float]:
    t = np.radians(theta_deg)
    return encode_normals(np.array([np.sin(t), 0.0, np.cos(t)])).tolist()


@functools.cache
def furnace_integrator_class(variant: str):
    mi = load_mitsuba(variant)
    import drjit as dr

    class FurnaceIntegrator(mi.SamplingIntegrator):
        """Camera ray, one BSDF sample; radiance 1 where it leaves (dot(n_g, w) > 0)."""

        def __init__(self, props=None):
            super().__init__(props if props is not None else mi.Properties())

        def sample(self, scene, sampler, ray, medium=None, active=True):
            si = scene.ray_intersect(ray, active)
            hit = active & si.is_valid()
            bsdf = si.bsdf(ray)
            bs, weight = bsdf.sample(
                mi.BSDFContext(), si, sampler.next_1d(hit), sampler.next_2d(hit), hit
            )
            leaves = hit & (dr.dot(si.n, si.to_world(bs.wo)) > 0) & (bs.pdf > 0)
            value = dr.select(leaves, weight, 0.0)
            return dr.select(hit, value, 1.0), active, []

        def aov_names(self):
            return []

        def to_string(self):
            return "FurnaceIntegrator[]"

    return FurnaceIntegrator


def cut_lobe_albedo(cos_theta: float, shadowing: bool = False, n: int = 600) -> float:
    """Albedo of a cosine lobe around n (angle theta to n_g) cut at the geometric surface,
    optionally times Mitsuba's shadowing term, by midpoint quadrature around n."""
    ct = float(np.clip(cos_theta, -1.0, 1.0))
    st = np.sqrt(max(0.0, 1.0 - ct * ct))
    u = (np.arange(n) + 0.5) / n
    a, b = np.meshgrid(u, u, indexing="ij")
    # Cosine-weighted directions around n = (st, 0, ct): r = sqrt(a), phi = 2 pi b.
    r, phi = np.sqrt(a), 2 * np.pi * b
    x, z = r * np.cos(phi), np.sqrt(1.0 - a)  # the lobe is symmetric in y
    # local frame of n: s = (ct, 0, -st), t = (0, 1, 0), n = (st, 0, ct)
    wz = x * -st + z * ct  # component along n_g
    value = (wz > 0).astype(float)
    if shadowing:
        tan2_theta = (1.0 - ct * ct) / max(ct * ct, 1e-12)
        alpha2 = min(0.125 * tan2_theta, 1.0)
        c = np.clip(wz, 1e-9, 1.0)  # Mitsuba measures w from the geometric normal
        tan2_w = (1.0 - c * c) / (c * c)
        value = value * 2.0 / (1.0 + np.sqrt(1.0 + alpha2 * tan2_w))
    return float(value.mean())


def expected_pixel(mode: str, shading_normal: np.ndarray, geo_normal: np.ndarray, shadowing):
    """Per-pixel expected furnace value of a mode (see the module docstring)."""
    if mode in ("flat", "microfacet"):
        return np.ones(shading_normal.shape[:-1])
    cos = np.clip(np.sum(shading_normal * geo_normal, -1), -1, 1)
    if mode == "mitsuba" and shadowing:
        keys = np.round(cos, 5)
        table = {k: cut_lobe_albedo(k, True) for k in np.unique(keys)}
        return np.vectorize(table.get)(keys)
    return (1.0 + cos) / 2.0


@dataclass
class FurnaceFigures:
    mode: str
    case: str
    mean: float
    se: float
    minimum: float
    maximum: float
    expected: float
    faces: dict = field(default_factory=dict)  # face label -> (mean, se, expected)

    def row(self) -> dict:
        return self.__dict__


def face_labels(geo_normal: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """'+x', '-y', ... per pixel from the geometric normal ('' off the object)."""
    axis = np.argmax(np.abs(geo_normal), -1)
    sign = np.take_along_axis(geo_normal, axis[..., None], -1)[..., 0] > 0
    names = np.array(["x", "y", "z"])[axis]
    labels = np.char.add(np.where(sign, "+", "-"), names)
    return np.where(valid, labels, "")


def interior(labels: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood lies on one face: a pixel's samples spread over its
    footprint, so edge pixels mix in the environment (1) or another face."""
    from scipy import ndimage

    keep = np.zeros(labels.shape, bool)
    for face in set(labels.ravel()) - {""}:
        keep |= ndimage.binary_erosion(labels == face, np.ones((3, 3), bool))
    return keep


def run_furnace(
    mode: str,
    case: str = "tilt",
    seeds: int = 6,
    width: int = 64,
    spp: int = 16,
    shadowing: bool = False,
    integrator: str = "furnace",
) -> tuple[FurnaceFigures, np.ndarray]:
    """Render the furnace `seeds` times; figures with standard errors over the seeds."""
    from .render import mode_normals
    from .scene import build_scene, prepare_objects

    normal_map = tilt_texel() if case == "tilt" else CUBE_NORMAL
    config = furnace_config(normal_map, width, spp, shadowing)
    mi = load_mitsuba(config.scene.render.variant)
    objects = prepare_objects(config)
    if integrator == "furnace":
        integ = furnace_integrator_class(mi.variant())()
    else:
        integ = {"type": "path", "max_depth": 64}
    scene, _ = build_scene(mi, config, objects, mode, integrator=integ)
    images = np.stack(
        [np.array(mi.render(scene, spp=spp, seed=s))[..., 0] for s in range(seeds)]
    ).astype(np.float64)
    hit, normals = mode_normals(config, objects, [mode])
    valid = hit.valid
    expected = expected_pixel(mode, normals[mode]["normal"], hit.geo_normal, shadowing)
    labels = face_labels(hit.geo_normal, valid)
    valid = interior(labels)
    per_seed = images[:, valid].mean(1)
    figures = FurnaceFigures(
        mode,
        case,
        float(per_seed.mean()),
        float(per_seed.std(ddof=1) / np.sqrt(seeds)),
        float(images.mean(0)[valid].min()),
        float(images.mean(0)[valid].max()),
        float(expected[valid].mean()),
    )
    for face in sorted(set(labels[valid])):
        here = (labels == face) & valid
        m = images[:, here].mean(1)
        figures.faces[face] = (
            float(m.mean()),
            float(m.std(ddof=1) / np.sqrt(seeds)),
            float(expected[here].mean()),
        )
    return figures, images.mean(0)
