"""How a render is split into passes, and whether the whole job fits in memory.

Passes. One `mi.render` call traces `pixels x spp` samples as one wavefront. Mitsuba 3.9.1
(`SamplingIntegrator::render`, src/render/integrator.cpp) splits a wavefront above 2^32 - 1
into passes of its own, which drop the remainder of `spp / spp_per_pass`, keep wavefronts
of nearly 2^32 samples and store the sampler's state per sample between passes
(`schedule_state`: PCG32 state and increment, 16 B/sample, 68 GB at 512x512 and spp
1100000). nmcompare never lets Mitsuba split: each pass has at most `MAX_PASS_SAMPLES`
samples, and the passes are averaged in float64, weighted by their spp. Within one call the
LLVM wavefront is one fused kernel whose sample state lives in registers: peak RSS does not
grow with spp (see `WAVEFRONT_BYTES_PER_SAMPLE`), so the wavefront limit, not memory, sets
the pass size on the CPU.

Seeds. Pass k of a render with seed s uses `(s + k * SEED_STRIDE) mod 2^32`. Pass 0 is s
itself, so a render that needs one pass is exactly one `mi.render(scene, spp, seed=s)`.
SEED_STRIDE is odd, so k -> k * SEED_STRIDE is a bijection of the integers mod 2^32: the
passes of one render (at most 2^32 of them) never share a seed. Mitsuba hashes the seed with
the sample index (`sample_tea_32`), so distinct seeds give unrelated streams.

Memory model (bytes; P = pixels, M = modes, T = texels of each texture, V/F = vertices/faces
of each mesh), the peak of two phases, plus what the process holds before rendering:

    base       BASE_BYTES (Python, Mitsuba, Dr.Jit, libLLVM, kernels)
    render     P * (RENDER_WORKING + FIRST_HIT_KEPT + KEPT_PER_MODE * M
                    [+ PASS_ACCUMULATOR when passes > 1])
               + pass samples * WAVEFRONT_BYTES_PER_SAMPLE
    write      P * (FIRST_HIT_KEPT + KEPT_PER_MODE * M + EXR_PER_CHANNEL * (6 M + 7)
                    + PNG_PER_MODE * M)
    textures   T * TEXEL_BYTES (the float32 array, Mitsuba's tensor and bitmap copies, twice
               while one mode's scene is built beside the last one's)
    mesh       V * VERTEX_BYTES + F * FACE_BYTES (numpy float64 arrays, Mitsuba's float32
               buffers and Embree's BVH, twice for the same reason)
    validate   P * RASTER_PER_PIXEL (eight RGBA float32 targets, read back and flipped)

Calibrated with `/usr/bin/time -f %M nmcompare render X.yaml --spp 1 --modes ...` of the
lab cube (two 512x512 textures, 2 cores): 1024x1024 flat 394 MiB, all four modes 521 MiB;
2048x2048 flat 1036 MiB, all four 1408 MiB. The fit gives 214 B/px for one mode, 27 B/px
per further mode and 189 MB of base; RENDER_WORKING is what is left of the 214 after the
images kept. Estimate / measured: 1.13, 1.00, 1.05, 1.00 at those four; 1.03 at 3072x3072
in flat and tbn (2309 MiB, not used in the fit); 1.18 at 256x256 with two 4096x4096 8-bit
textures (1811 MiB: 51 B/texel measured, 60 modelled). So 16384x16384 (2^28 px) needs about
54 GiB in one mode and 101 GiB in four: more than a 24 GiB machine has.
The write phase, recalibrated when the PNG moved to a thread beside the EXR's write:
`/usr/bin/time -f %M nmcompare render` of the lab cube at 4 spp, four modes (2026-12-21,
quiet): 2048x2048 1775 MiB, 4096x4096 6544 MiB (5647 MiB with the PNG after the EXR),
397 B/px between the two against the 293 modelled before; now 403 B/px, estimate /
measured 1.04 and 1.02.
Checked with benchmarks/bench_assets.py (1M triangles, two 4096x4096 maps, 256x256, 2 cores,
`/usr/bin/time -v`): validate (mitsuba, tbn) measured 2.13 GiB, estimated 2.54; render (four
modes) 1.73 GiB, estimated 2.52. Before the modes' textures shared one padded texel copy
(`shaders.packed_texels`) validate peaked at 3.46 GiB, over this estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nmcompare.core.errors import UserError

UINT32 = 2**32
MAX_PASS_SAMPLES = 2**30
"""Samples in one `mi.render` call. Measured to work: 1.07e9 (32x32 at 1048577 spp, one
call, 42 s) and 1.43e9 (1024x1024 at 1366 spp, three passes). 2^31 + 2^26 did not finish in
400 s on shared cores, so that boundary is untested; passes cost ~nothing extra, so stay in
what was measured, half of the 2^31 the issue names."""
SEED_STRIDE = 0x9E3779B9  # odd (2^32 / golden ratio): k -> k * stride is a bijection mod 2^32
PASS_MEMORY_BYTES = 2 * 2**30
"""Memory one pass's wavefront may take (binds only where a sample costs memory)."""

# Measured: peak RSS of one pass minus RSS before it, llvm_ad_rgb, cube, 2 cores
# (`resource.getrusage` in a fresh process after a warm-up render): 256x256 at 64, 256 and
# 1024 spp in flat, and 1024 spp in tbn and mitsuba: 0 KiB each time, i.e. below
# 1 KiB / 67M samples = 1.5e-5 B/sample. Sample state stays in registers of one kernel.
WAVEFRONT_BYTES_PER_SAMPLE = 0.0

BASE_BYTES = 200 * 2**20
KEPT_PER_MODE = 24  # radiance + shading normal, float32 RGB each
FIRST_HIT_KEPT = 41  # valid (1), position (12), uv (8), geo_normal (12), object/prim id (8)
RENDER_WORKING = 149  # calibrated: 214 B/px for one mode, less the images kept above
PASS_ACCUMULATOR = 48  # float64 RGB sum and the float64 copy of one pass
EXR_PER_CHANNEL = 6  # float32 channels as written, and OpenEXR's own buffers (measured, below)
PNG_PER_MODE = 20  # tonemap intermediates, uint8 tiles and canvas, drawn while the EXR is written
TEXEL_BYTES = 12 * 5  # float32 RGB: the array, Mitsuba's tensor and bitmap, x2 scenes
VERTEX_BYTES = 80 + 2 * 96  # numpy float64 p, n, uv + float32 tangents; Mitsuba's, x2
FACE_BYTES = 24 + 2 * (24 + 128)  # int64 faces; Mitsuba's uint32 faces and Embree's BVH, x2
RASTER_PER_PIXEL = 8 * 16 * 3  # eight RGBA float32 targets: GL, read back, flipped copy


@dataclass(frozen=True)
class PassPlan:
    """`count` passes: the first `extra` of `base + 1` spp, the rest of `base` (no list, so
    a plan of 10^9 passes costs nothing to hold)."""

    count: int
    base: int
    extra: int

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        for k in range(self.count):
            yield self.base + 1 if k < self.extra else self.base

    @property
    def largest(self) -> int:
        return self.base + 1 if self.extra else self.base


def plan_passes(
    pixels: int,
    spp: int,
    max_samples: int = MAX_PASS_SAMPLES,
    memory_bytes: int = PASS_MEMORY_BYTES,
) -> PassPlan:
    """The spp of each pass: as few passes as the wavefront limit and the memory budget
    allow, of equal size (differing by at most one). Mitsuba compiles one kernel for a
    power-of-two spp (it shifts by log2(spp)) and one for any other, so up to 16 more
    passes are tried to keep every pass in one class; failing that (small passes such as
    {3, 4}), the second class costs one more kernel, once."""
    cap = max(1, max_samples // pixels)
    if WAVEFRONT_BYTES_PER_SAMPLE > 0:
        cap = min(cap, max(1, int(memory_bytes // (pixels * WAVEFRONT_BYTES_PER_SAMPLE))))
    fewest = -(-spp // cap)
    for count in range(fewest, min(fewest + 16, spp) + 1):
        base, extra = divmod(spp, count)
        if not extra or _is_pow2(base) == _is_pow2(base + 1):
            return PassPlan(count, base, extra)
    return PassPlan(fewest, *divmod(spp, fewest))


def _is_pow2(n: int) -> bool:
    return n & (n - 1) == 0


def pass_seed(seed: int, k: int) -> int:
    """The seed of pass k (see the module docstring): pass 0 keeps `seed`."""
    if not 0 <= k < UINT32:
        raise ValueError("more passes than distinct 32-bit seeds")
    return (seed + k * SEED_STRIDE) % UINT32


@dataclass
class Estimate:
    """Peak memory of a job in bytes, by part (see the module docstring)."""

    base: int
    images: int  # the larger of the render and the write phase
    textures: int
    mesh: int
    validate: int = 0

    @property
    def total(self) -> int:
        return self.base + self.images + self.textures + self.mesh + self.validate


def estimate(
    width: int,
    height: int,
    modes: int,
    spp: int = 1,
    texels: int = 0,
    vertices: int = 0,
    faces: int = 0,
    validate: bool = False,
) -> Estimate:
    """Peak bytes of rendering `modes` modes at width x height (and validating, if asked)."""
    pixels = width * height
    passes = plan_passes(pixels, spp)
    render = pixels * (RENDER_WORKING + FIRST_HIT_KEPT + KEPT_PER_MODE * modes)
    if len(passes) > 1:
        render += pixels * PASS_ACCUMULATOR
    render += int(pixels * passes.largest * WAVEFRONT_BYTES_PER_SAMPLE)
    write = pixels * (
        FIRST_HIT_KEPT
        + KEPT_PER_MODE * modes
        + EXR_PER_CHANNEL * (6 * modes + 7)
        + PNG_PER_MODE * modes
    )
    return Estimate(
        base=BASE_BYTES,
        images=max(render, write),
        textures=texels * TEXEL_BYTES,
        mesh=vertices * VERTEX_BYTES + faces * FACE_BYTES,
        validate=pixels * RASTER_PER_PIXEL if validate else 0,
    )


def estimate_job(config, modes: list[str], spp: int, objects=None, validate=False) -> Estimate:
    """`estimate` for a scene; without prepared `objects` textures and meshes count 0."""
    cam = config.scene.camera
    texels = vertices = faces = 0
    counted = set()  # parts sharing an image share its textures (`scene.SharedInputs`)
    for obj in objects or ():
        for image in obj.images():  # a one-channel array (roughness) costs a third
            if image.shape[:2] != (1, 1) and id(image) not in counted:
                counted.add(id(image))
                texels += -(-image.size // 3)
        vertices += len(obj.mesh.positions)
        faces += len(obj.mesh.faces)
    return estimate(cam.width, cam.height, len(modes), spp, texels, vertices, faces, validate)


def available_bytes() -> int | None:
    """Memory this process may still take: the smallest of MemAvailable and the cgroup's
    limit less its usage (cgroup v2, else v1); None where neither can be read."""
    found = []
    meminfo = _read("/proc/meminfo")
    for line in (meminfo or "").splitlines():
        if line.startswith("MemAvailable:"):
            found.append(int(line.split()[1]) * 1024)
    for limit_path, usage_path in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        limit, usage = _read(limit_path), _read(usage_path)
        if limit and usage and limit.strip().isdigit() and usage.strip().isdigit():
            if int(limit) < 2**60:  # v1 writes a huge number for "no limit", v2 "max"
                found.append(max(0, int(limit) - int(usage)))
            break
    return min(found) if found else None


def _read(path: str) -> str | None:
    try:
        return Path(path).read_text()
    except OSError:
        return None


def _rss_bytes() -> int:
    """Resident memory of this process now (already counted by `available_bytes`' kernel)."""
    status = _read("/proc/self/status") or ""
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def room_for(job: Estimate, available: int | None = None) -> int | None:
    """The bytes `job` may use: what is available, plus what the process already holds
    (its RSS: interpreter, loaded textures), which is part of the estimate but not of what
    is available; None where no figure can be read (not Linux)."""
    available = available_bytes() if available is None else available
    if available is None:
        return None
    return available + min(_rss_bytes(), job.total)


def check_fits(job: Estimate, where: str, available: int | None = None) -> None:
    """Refuse a job whose estimate exceeds what is available, in one sentence."""
    room = room_for(job, available)
    if room is None or job.total <= room:
        return  # fits, or no figure to compare with: render and see
    raise UserError(
        f"{where}: this job needs about {_gib(job.total)} of memory at its peak "
        f"(images {_gib(job.images)}, textures {_gib(job.textures)}, mesh {_gib(job.mesh)}) "
        f"but only {_gib(room)} is available; lower camera.width and camera.height, render "
        "fewer modes (--modes) or use smaller textures."
    )


def check_textures(texels: int, count: int, image: str, where: str) -> None:
    """Refuse, before `image` is decoded, a scene whose distinct textures so far (`count`
    of them, `texels` in all, `image` the last) would not fit once rendered
    (`TEXEL_BYTES` each, plus `BASE_BYTES`): `estimate_job` runs only after every texture
    is loaded, too late for a scene of many large images on a small machine."""
    job = Estimate(BASE_BYTES, 0, texels * TEXEL_BYTES, 0, 0)
    room = room_for(job)
    if room is None or job.total <= room:
        return
    raise UserError(
        f"{where}: with image '{image}' the scene's {count} distinct texture(s) need about "
        f"{_gib(job.total)} of memory once rendered, but only {_gib(room)} is available; use "
        "smaller textures or fewer distinct images (parts that name one image share it)."
    )


def _gib(n: int) -> str:
    return f"{n / 2**30:.1f} GiB"
