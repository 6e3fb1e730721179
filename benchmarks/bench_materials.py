"""What an asset's materials cost and how close the mapping is (`nmcompare.modes.material`).

Run: `.venv/bin/python benchmarks/bench_materials.py --mapping` prints the directional
albedo of Mitsuba's `principled` (as nmcompare configures it) beside glTF 2.0's reference
BRDF (appendix B, written out here in numpy), by a midpoint rule over the hemisphere.

`.venv/bin/python benchmarks/bench_materials.py --rig MODEL.glb [--spp 16 32 64]
[--seeds 8] [--size 256] [--material principled] [--modes tbn]` renders a mesh file as
`nmcompare render MODEL.glb` does (its materials, the default light rig, the automatic
camera) at each spp with independent seeds and prints, per mode and spp: seconds per
render (the median over seeds, after one warm-up render), and the relative noise over the
model's pixels: per pixel the standard deviation over seeds over the mean (its median and
90th percentile), of the linear radiance and of what the PNG preview shows (sRGB of the
radiance clipped to [0, 1]), the displayed image's relative RMS noise sqrt(mean var) /
mean, and the pixels that sparkle (radiance over `SPARKLE` in some seed). Models
are not part of the repository (Khronos' glTF-Sample-Assets: DamagedHelmet, BoomBox,
WaterBottle).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np


def hemisphere(n: int):
    """Midpoint directions and weights over the upper hemisphere in polar angle and
    azimuth (d omega = sin theta d theta d phi): n steps of 90 / n degrees resolve the
    narrowest lobe shown (alpha = 0.01, about 0.6 degrees wide) at n = 1536."""
    theta = (np.arange(n) + 0.5) / n * np.pi / 2
    phi = 2 * np.pi * (np.arange(2 * n) + 0.5) / (2 * n)
    theta, phi = (a.ravel() for a in np.meshgrid(theta, phi, indexing="ij"))
    s = np.sin(theta)
    wo = np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)], -1)
    return wo, s * (np.pi / 2 / n) * (2 * np.pi / (2 * n))


def gltf_brdf(base, metallic, roughness, wi, wo):
    """glTF 2.0 appendix B: mix(dielectric, metal, metallic), times n.l.
    dielectric = fresnel_mix(0.04, diffuse base / pi, specular); metal = conductor
    Schlick from base; specular = V D, alpha = roughness^2, separable Smith."""
    a2 = max(roughness**4, 1e-12)
    h = wi + wo
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    nh, vh = h[:, 2], np.abs(np.einsum("ij,ij->i", h, wi))
    d = a2 / (np.pi * (nh**2 * (a2 - 1) + 1) ** 2)

    def g1(c):
        return 2 * c / (c + np.sqrt(a2 + (1 - a2) * c**2))

    spec = g1(wi[:, 2]) * g1(wo[:, 2]) / (4 * wi[:, 2] * wo[:, 2]) * d
    weight = (1 - vh) ** 5
    f_dielectric = 0.04 + 0.96 * weight
    dielectric = (1 - f_dielectric)[:, None] * base / np.pi + (f_dielectric * spec)[:, None]
    f_metal = base + (1 - base) * weight[:, None]
    metal = f_metal * spec[:, None]
    return ((1 - metallic) * dielectric + metallic * metal) * wo[:, 2:3]


def mapping(n: int = 1536) -> None:
    import nmcompare  # noqa: F401  (sets DRJIT_LIBLLVM_PATH)
    from nmcompare.core.backend import load_mitsuba

    mi = load_mitsuba()
    import drjit as dr

    wo, dw = hemisphere(n)
    rows = []
    for metallic in (0.0, 1.0):
        for roughness in (0.1, 0.5, 1.0):
            for base in (0.2, 0.8):
                bsdf = mi.load_dict(
                    {
                        "type": "principled",
                        "base_color": {"type": "rgb", "value": [base] * 3},
                        "metallic": metallic,
                        "roughness": roughness,
                        "specular": 0.5,
                    }
                )
                for degrees in (0, 30, 60, 80):
                    t = np.radians(degrees)
                    wi = np.repeat([[np.sin(t), 0.0, np.cos(t)]], len(wo), axis=0)
                    si = dr.zeros(mi.SurfaceInteraction3f, len(wo))
                    si.sh_frame, si.n, si.t = (
                        mi.Frame3f(mi.Vector3f(0, 0, 1)),
                        mi.Vector3f(0, 0, 1),
                        1,
                    )
                    si.wi = mi.Vector3f(*wi.T.astype(np.float32))
                    value = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(*wo.T.astype(np.float32)))
                    ours = float(np.array(value)[0] @ dw)
                    ref = float(
                        gltf_brdf(np.array([base] * 3), metallic, roughness, wi, wo)[:, 0] @ dw
                    )
                    rows.append((metallic, roughness, base, degrees, ours, ref))
    print("metallic roughness base  angle  mitsuba  gltf    difference")
    for m, r, b, a, ours, ref in rows:
        print(f"{m:8.1f} {r:9.1f} {b:5.1f} {a:5d}  {ours:.4f}   {ref:.4f}  {ours - ref:+.4f}")


def rig(path: Path, spps, seeds: int, size: int, material: str, modes) -> None:
    import nmcompare  # noqa: F401
    from nmcompare.assets.asset import DEFAULT_LIGHTS, AssetOptions, config_for_asset
    from nmcompare.core.backend import load_mitsuba
    from nmcompare.core.provenance import machine
    from nmcompare.rendering.plan import make_plan
    from nmcompare.rendering.renderer import first_hit
    from nmcompare.scene.build import build_scene
    from nmcompare.scene.prepare import prepare_objects

    print(f"machine: {machine()}; load average {os.getloadavg()}")
    print(f"model: {path}; {size}x{size}; material {material}; lights {DEFAULT_LIGHTS}")
    config = config_for_asset(path, AssetOptions(size=size, material=material))
    start = time.perf_counter()
    objects = prepare_objects(config)
    print(f"prepare: {time.perf_counter() - start:.2f} s, {len(objects)} object(s)")
    mi = load_mitsuba(config.scene.render.variant)
    print(
        "mode  spp  s/render | HDR: median rel. noise  p90  sparkle px | display: "
        "median rel. noise  p90  image rel. RMS"
    )
    for mode in modes:
        for spp in spps:
            plan = make_plan(config, objects, [mode], spp=spp)
            scene, parts = build_scene(mi, config, objects, mode, plan=plan)
            hit, _ = first_hit(mi, scene, parts)
            on = hit.object_id >= 0
            np.array(mi.render(scene, spp=spp, seed=10_000))  # warm-up: kernels compiled
            images, seconds = [], []
            for seed in range(seeds):
                t0 = time.perf_counter()
                image = np.array(mi.render(scene, spp=spp, seed=seed))[..., :3]
                seconds.append(time.perf_counter() - t0)
                images.append(image[on].astype(np.float64))
            hdr = np.stack(images)  # (seeds, pixels, 3)
            sparkle = int((hdr.max(axis=(0, 2)) > SPARKLE).sum())
            shown = srgb(np.clip(hdr, 0.0, 1.0))  # what the PNG preview shows
            hdr_rel = relative_noise(hdr.mean(axis=-1))
            shown_rel = relative_noise(shown.mean(axis=-1))
            sd = shown.mean(axis=-1).std(axis=0, ddof=1)
            image_rel = np.sqrt(np.mean(sd**2)) / np.mean(shown)
            print(
                f"{mode:5} {spp:4d}  {np.median(seconds):8.2f} | {np.median(hdr_rel):.3f}  "
                f"{np.percentile(hdr_rel, 90):.3f}  {sparkle:5d} | {np.median(shown_rel):.3f}  "
                f"{np.percentile(shown_rel, 90):.3f}  {image_rel:.3f}"
            )


def relative_noise(values: np.ndarray) -> np.ndarray:
    """Per pixel sd over seeds / mean, where the mean is above 5% of the median pixel."""
    mean, sd = values.mean(axis=0), values.std(axis=0, ddof=1)
    lit = mean > 0.05 * np.median(mean)
    return sd[lit] / mean[lit]


SPARKLE = 10.0
"""Radiance above which a pixel counts as a sparkle: a delta light's highlight on a
near-mirror (glTF roughness 0 is alpha 0.001 in Mitsuba), smaller than the pixel."""


def srgb(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mapping", action="store_true")
    parser.add_argument("--rig", type=Path, metavar="MODEL")
    parser.add_argument("--spp", type=int, nargs="+", default=[16, 32, 64])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--material", default="principled")
    parser.add_argument("--modes", default="tbn")
    args = parser.parse_args()
    if args.mapping:
        mapping()
    if args.rig:
        rig(args.rig, args.spp, args.seeds, args.size, args.material, args.modes.split(","))


if __name__ == "__main__":
    main()
