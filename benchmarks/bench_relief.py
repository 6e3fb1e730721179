"""The `displaced` mode's cost and what it shows (a benchmark that prints, not a test).

.venv/bin/python benchmarks/bench_relief.py build [--size 128] [--spp 16]
    per relief.resolution 1, 2, 4 on scenes/cube.yaml, each in a fresh process: build
    seconds (integration + displacement), triangles, mesh MiB, peak RSS, the Mitsuba
    scene's load (its BVH), the first render's seconds (kernels) and a warm one's
.venv/bin/python benchmarks/bench_relief.py integrate [--texels 4096]
    Frankot-Chellappa on a smooth random map: seconds and peak numpy memory
.venv/bin/python benchmarks/bench_relief.py compare [--size 128] [--spp 256]
    RMSE (and FLIP, HDR, when `flip_evaluator` is installed) of flat, no_tangent,
    mitsuba and tbn against displaced on scenes/cube.yaml, per visible face and overall,
    under the scene's lights and under one light 80 degrees from the +z face's normal
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from nmcompare.core import relief  # noqa: E402
from nmcompare.scene.config import load_config  # noqa: E402

CUBE = REPO / "nmcompare" / "data" / "scenes" / "cube.yaml"
FACES = ("+x", "-x", "+y", "-y", "+z", "-z")  # meshes.CUBE_FACES order: prim // 2


def _config(size: int, spp: int, resolution: int = 1, lights=None):
    config = load_config(CUBE)
    config.scene.camera.width = config.scene.camera.height = size
    config.scene.render.spp = spp
    config.scene.objects[0].relief.resolution = resolution
    if lights is not None:
        config.scene.lights = lights
    return config


def build_child(resolution: int, size: int, spp: int) -> None:
    """One resolution in this process: prints a JSON line."""
    from nmcompare.rendering.renderer import render
    from nmcompare.scene.prepare import prepare_objects

    config = _config(size, spp, resolution)
    objects = prepare_objects(config)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    mesh = relief.relief_for(config, objects[0])
    rss_built = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    from nmcompare.core.backend import load_mitsuba
    from nmcompare.rendering.plan import make_plan
    from nmcompare.scene.build import build_scene

    mi = load_mitsuba(config.scene.render.variant)
    start = time.perf_counter()
    build_scene(mi, config, objects, "displaced", plan=make_plan(config, objects, ["displaced"]))
    load = time.perf_counter() - start
    first = render(config, modes=["displaced"], objects=objects).modes["displaced"].seconds
    warm = render(config, modes=["displaced"], objects=objects).modes["displaced"].seconds
    print(
        json.dumps(
            {
                "resolution": resolution,
                "triangles": len(mesh.faces),
                "vertices": len(mesh.positions),
                "build_s": mesh.seconds,
                "mesh_mib": mesh.nbytes / 2**20,
                "rss_before_mib": rss_before / 1024,
                "rss_after_build_mib": rss_built / 1024,
                "rss_peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "scene_load_s": load,
                "first_render_s": first,
                "warm_render_s": warm,
            }
        )
    )


def build(args) -> None:
    print(f"scenes/cube.yaml, displaced, {args.size}x{args.size}, {args.spp} spp, plan auto")
    print(
        "res  triangles  build s  mesh MiB  RSS before/built/peak MiB  scene load s"
        "  1st render s  warm s"
    )
    for resolution in (1, 2, 4):
        out = (
            subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "_child",
                    str(resolution),
                    str(args.size),
                    str(args.spp),
                ],
                capture_output=True,
                text=True,
                check=True,
            )
            .stdout.strip()
            .splitlines()[-1]
        )
        r = json.loads(out)
        print(
            f"{r['resolution']:>3}  {r['triangles']:>9,}  {r['build_s']:7.2f}  "
            f"{r['mesh_mib']:8.0f}  {r['rss_before_mib']:6.0f} / {r['rss_after_build_mib']:5.0f}"
            f" / {r['rss_peak_mib']:5.0f}        {r['scene_load_s']:8.2f}"
            f"      {r['first_render_s']:8.2f}  "
            f"{r['warm_render_s']:6.2f}"
        )


def integrate(args) -> None:
    n = args.texels
    rng = np.random.default_rng(0)
    spectrum = rng.normal(size=(n, n // 2 + 1)) + 1j * rng.normal(size=(n, n // 2 + 1))
    k = np.hypot(np.fft.fftfreq(n)[:, None], np.fft.rfftfreq(n)[None, :])
    spectrum *= np.exp(-((k / 0.01) ** 2))
    height = np.fft.irfft2(spectrum, s=(n, n))
    height *= 5.0 / height.std()
    texels = relief.encode_height(height)
    del spectrum, k, height
    tracemalloc.start()
    start = time.perf_counter()
    field = relief.integrate_normal_map(texels)
    seconds = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(
        f"{n}x{n} map ({texels.nbytes / 2**20:.0f} MiB float32 texels): {seconds:.2f} s, "
        f"peak {peak / 2**20:.0f} MiB above the input ({peak / n / n:.0f} bytes/texel), "
        f"residual {field.residual_deg:.2e} deg"
    )


def compare(args) -> None:
    from nmcompare.rendering.renderer import render
    from nmcompare.scene.config import DirectionalLight

    try:
        import flip_evaluator
    except ImportError:
        flip_evaluator = None
    tilt = np.radians(80.0)
    grazing = [DirectionalLight(type="directional", direction=(-np.sin(tilt), 0.0, -np.cos(tilt)))]
    cases = (("scene's lights", "default", None), ("80 deg from +z's normal", "grazing", grazing))
    for label, slug, lights in cases:
        config = _config(args.size, args.spp, 1, lights)
        modes = ["flat", "no_tangent", "mitsuba", "tbn", "displaced"]
        result = render(config, modes=modes)
        truth = result.modes["displaced"].radiance
        face = np.where(result.first_hit.valid, result.first_hit.prim_id // 2, -1)
        seen = [f for f in range(6) if (face == f).sum() > 100]
        heads = "  ".join(f"{FACES[f]:>8}" for f in seen)
        print(f"\n{label}: RMSE against displaced ({args.size}^2, {args.spp} spp)")
        print(f"{'mode':<11} {'overall':>8}  {heads}" + ("    FLIP" if flip_evaluator else ""))
        for mode in modes[:-1]:
            diff = (result.modes[mode].radiance - truth) ** 2
            per = [np.sqrt(diff[face == f].mean()) for f in seen]
            line = f"{mode:<11} {np.sqrt(diff[face >= 0].mean()):8.4f}  " + "  ".join(
                f"{v:8.4f}" for v in per
            )
            if flip_evaluator:
                flip = flip_evaluator.evaluate(truth, result.modes[mode].radiance, "HDR")[1]
                line += f"  {flip:6.4f}"
            print(line)
        print(f"{'mean/truth':<11} {'overall':>8}  {heads}   (per-face mean radiance ratio)")
        for mode in modes[:-1]:
            img, ratio = result.modes[mode].radiance, []
            for f in [None, *seen]:
                where = face >= 0 if f is None else face == f
                ratio.append(img[where].mean() / truth[where].mean())
            print(f"{mode:<11} " + "  ".join(f"{v:8.3f}" for v in ratio))
        config.scene.render.seed = 1  # the truth's own noise: a second seed
        again = render(config, modes=["displaced"]).modes["displaced"].radiance
        noise = np.sqrt(((again - truth)[face >= 0] ** 2).mean() / 2)
        print(f"displaced's own noise (RMSE of one render, from 2 seeds): {noise:.4f}")
        if args.out:
            _save_sheet(result, modes, Path(args.out) / f"relief_{slug}.png")
        print(
            "mean radiance: "
            + ", ".join(f"{m} {result.modes[m].radiance.mean():.4f}" for m in modes)
            + f"; displaced {result.modes['displaced'].geometry}"
        )


def _save_sheet(result, modes, path: Path) -> None:
    """Radiance of every mode (top, sRGB, exposure x4) and |mode - displaced| (bottom,
    mean of RGB, white at 0.1)."""
    from PIL import Image

    from nmcompare.core.conventions import linear_to_srgb

    truth = result.modes["displaced"].radiance
    top = [linear_to_srgb(4.0 * result.modes[m].radiance) for m in modes]
    bottom = [
        np.repeat(
            np.clip(np.abs(result.modes[m].radiance - truth).mean(-1) / 0.1, 0, 1), 3
        ).reshape(truth.shape)
        for m in modes
    ]
    sheet = np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.rint(sheet * 255).astype(np.uint8)).save(path)
    print(f"wrote {path} (columns: {', '.join(modes)})")


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_child":
        build_child(*map(int, argv[1:4]))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("build", "integrate", "compare"))
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--texels", type=int, default=4096)
    parser.add_argument("--out", help="compare: folder for the picture sheets")
    args = parser.parse_args(argv)
    {"build": build, "integrate": integrate, "compare": compare}[args.what](args)


if __name__ == "__main__":
    main()
