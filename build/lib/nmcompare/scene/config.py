"""Scene configuration: the YAML schema, its validation and its error messages.

A config is read once, validated against the pydantic models below, and has its paths
resolved relative to the YAML file. Every mistake becomes one `UserError` sentence that
names the file, the line, the key and what to do: an unknown key comes with the nearest
valid one, a wrong type or range with the value given.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
)
from pydantic import (
    Strict as StrictType,
)

from nmcompare.core.conventions import NORMAL_CONVENTIONS
from nmcompare.core.errors import UserError, cut, quote
from nmcompare.data import example_names, example_scene
from nmcompare.io import inputs
from nmcompare.io.textures import MAX_IMAGE_SIZE
from nmcompare.modes import DEFAULT_MODES, NAMES

MODES = NAMES
"""Shading modes, in the order they are shown: see `nmcompare.modes.perturbed`."""

MAX_SPP = 2**31 - 1
"""Samples per pixel: the EXR header stores spp as a 32-bit signed int, and Mitsuba takes
one pass's spp as uint32; more are rendered in passes (`nmcompare.core.budget`) up to this."""
TANGENT_METHODS = ("face", "vertex", "mikktspace", "supplied")
"""`supplied`: the tangents a mesh file carries (glTF TANGENT); the rest are computed."""
BUILTIN_MESHES = ("cube",)
MATERIAL = "material"
"""`albedo: material` / `normal_map: material`: the texture that the mesh file's own
material names for the object's `part` (see `nmcompare.io.materials`)."""

# Limits checked where the scene file is read, so nothing overflows later. Mitsuba works
# in float32 (largest value 3.4e38): coordinates stay within MAX_COORDINATE so products of
# two (areas, dot products) stay finite; the view distance within what its clip planes and
# projection take (measured: a cube at distance 5.6e12 renders, at 5.6e14 it vanishes);
# colours within MAX_COLOR so sums over many samples stay finite.
FLOAT32_MAX = float(np.finfo(np.float32).max)
MAX_COORDINATE = 1e18
MIN_DIRECTION = 1e-18  # a direction needs a component this large (normalised in float32)
VIEW_DISTANCE = (1e-12, 1e12)
MAX_COLOR = 1e30
MAX_NORMAL_SCALE = 1e6
MAX_SEED = 2**32 - 1  # Mitsuba's seeds are uint32
MAX_DEPTH = 1024  # Mitsuba takes up to 2^31 - 1; Russian roulette (from depth 5, survival
# at most 0.95 per bounce) has ended all but 1e-22 of the paths long before 1024
MAX_NAME_LENGTH = 200  # <name>.validate.no_tangent.png and its temporary fit in 255 bytes
MIN_FOV = 1e-6
"""Degrees. Mitsuba takes the field of view as float32, where 1e-320 is 0 and refused."""
MAX_SCENE_BYTES = 1 << 20
MAX_NESTING = 32  # the schema needs 5 levels; PyYAML's composer recurses per level
MAX_ALIAS_NODES = 10_000  # nodes that aliases may add when expanded (an alias bomb)


def sci_text(x: float) -> str:
    """1e18 rather than 1e+18 in messages."""
    return f"{x:.3g}".replace("e+", "e")


def _within(limit: float, what: str):
    def check(value: float) -> float:
        if abs(value) > limit:
            bound = f"at most {sci_text(limit)}" if value > 0 else f"within +-{sci_text(limit)}"
            raise ValueError(
                f"{what} must be {bound}, because Mitsuba works in float32 (largest value "
                f"{sci_text(FLOAT32_MAX)}) and later sums and products must stay finite"
            )
        return value

    return AfterValidator(check)


# Strict: a YAML `true` is not the number 1 (pydantic's default would take it), and a
# float is not an integer; an integer is still a float (`fov: 40`).
StrictFloat = Annotated[float, StrictType()]
StrictInt = Annotated[int, StrictType()]
PositiveInt = Annotated[int, StrictType(), Field(gt=0)]
Coordinate = Annotated[float, StrictType(), _within(MAX_COORDINATE, "coordinates")]
Color = Annotated[float, StrictType(), Field(ge=0), _within(MAX_COLOR, "colours and light values")]
Vec3 = tuple[Coordinate, Coordinate, Coordinate]
NonNegVec3 = tuple[Color, Color, Color]
Reflectance = Annotated[float, StrictType(), Field(ge=0, le=1)]
Albedo = tuple[Reflectance, Reflectance, Reflectance]
"""A surface reflects at most what it receives: Mitsuba refuses a constant above 1."""


def _float32_direction(value, what: str):
    if max(abs(c) for c in value) < MIN_DIRECTION:
        raise ValueError(
            f"{what} needs a component of magnitude at least {sci_text(MIN_DIRECTION)} "
            "(Mitsuba normalises it in float32, where a smaller one becomes 0)"
        )
    return value


class Strict(BaseModel):
    """Base model: unknown keys are errors, and values are checked on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class Camera(Strict):
    origin: Vec3 = (3.0, 2.5, 4.0)
    target: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 1.0, 0.0)
    fov: Annotated[float, StrictType(), Field(ge=MIN_FOV, lt=180)] = 40.0
    """Field of view in degrees, along the image's horizontal axis."""
    width: Annotated[int, StrictType(), Field(gt=0, le=MAX_IMAGE_SIZE)] = 512
    height: Annotated[int, StrictType(), Field(gt=0, le=MAX_IMAGE_SIZE)] = 512
    auto: bool = False
    """Frame the objects' bounding sphere (`nmcompare.scene.framing`); origin, target and up are
    then computed when the meshes are loaded. `camera: auto` is short for `{auto: true}`."""
    view: Vec3 | None = None
    """With `auto`: the direction from the model's centre toward the camera
    (default: that of the default origin, (3, 2.5, 4))."""

    @field_validator("view")
    @classmethod
    def _view_direction(cls, value, info):
        if value is not None:
            if not info.data.get("auto"):
                raise ValueError("'view' applies to an automatic camera only; add auto: true")
            _float32_direction(value, "'view'")
        return value

    @field_validator("target")
    @classmethod
    def _view_distance(cls, value, info):
        """Clip planes (1e-3 and 1e3 times the distance) and Mitsuba's float32 look_at
        must stay finite and non-degenerate."""
        origin = info.data.get("origin")
        if origin is None:
            return value
        if tuple(value) == tuple(origin):
            raise ValueError("the target must differ from the origin")
        o, t = np.array(origin, np.float64), np.array(value, np.float64)
        distance = float(np.linalg.norm(t - o))
        lo, hi = VIEW_DISTANCE
        if not lo <= distance <= hi:
            raise ValueError(
                f"the view distance |target - origin| = {distance:.3g} is outside "
                f"{sci_text(lo)}..{sci_text(hi)}, where Mitsuba's float32 clip planes work; "
                "scale the scene (camera, objects, lights) toward unit size"
            )
        d32 = float(np.linalg.norm((t.astype(np.float32) - o.astype(np.float32)), ord=2))
        if abs(d32 - distance) > 1e-3 * distance:
            raise ValueError(
                "origin and target are too far from the world origin for their distance "
                "to survive float32 rounding; move the scene toward the world origin"
            )
        return value

    @field_validator("up")
    @classmethod
    def _up_not_along_view(cls, value, info):
        origin, target = info.data.get("origin"), info.data.get("target")
        if origin is None or target is None:
            return value
        view = [t - o for t, o in zip(target, origin, strict=True)]
        cross = (
            view[1] * value[2] - view[2] * value[1],
            view[2] * value[0] - view[0] * value[2],
            view[0] * value[1] - view[1] * value[0],
        )
        _float32_direction(value, "'up'")
        scale = sum(v * v for v in view) ** 0.5 * sum(u * u for u in value) ** 0.5
        if scale == 0 or sum(c * c for c in cross) ** 0.5 < 1e-6 * scale:
            raise ValueError("'up' must be non-zero and not parallel to target - origin")
        return value

    def clip_planes(self) -> tuple[float, float]:
        """(near, far) for both renderers, relative to the viewing distance, so a scene
        scaled by 1e-4 or 1e4 frames the same way (Mitsuba's fixed 0.01 would not)."""
        distance = sum((a - b) ** 2 for a, b in zip(self.origin, self.target, strict=True)) ** 0.5
        return 1e-3 * distance, 1e3 * distance


class Render(Strict):
    spp: Annotated[int, StrictType(), Field(gt=0, le=MAX_SPP)] = 64
    seed: Annotated[int, StrictType(), Field(ge=0, le=MAX_SEED)] = 0
    max_depth: Literal["auto"] | Annotated[int, StrictType(), Field(ge=1, le=MAX_DEPTH)] = "auto"
    variant: Literal["llvm_ad_rgb", "cuda_ad_rgb"] = "llvm_ad_rgb"


class MitsubaNormalmap(Strict):
    """Options of Mitsuba's own `normalmap` BSDF, used by the `mitsuba` mode."""

    flip_invalid_normals: bool = True
    use_shadowing_function: bool = True


class Transform(Strict):
    """Applied to the mesh before anything else: scale, then rotate (X, Y, Z), then translate.

    A negative scale factor mirrors the mesh, which mirrors its UV layout too: the
    tangent handedness w becomes -1 (winding is kept outward)."""

    translate: Vec3 = (0.0, 0.0, 0.0)
    rotate: Vec3 = (0.0, 0.0, 0.0)
    """Euler angles in degrees, applied about X, then Y, then Z."""
    scale: StrictFloat | tuple[StrictFloat, StrictFloat, StrictFloat] = 1.0
    """A number or [x, y, z]; an odd number of negative factors mirrors."""

    @field_validator("scale")
    @classmethod
    def _nonzero_scale(cls, value):
        factors = value if isinstance(value, tuple) else (value,)
        if min(abs(v) for v in factors) == 0:
            raise ValueError("scale factors must not be 0 (negative ones mirror)")
        return value


class Relief(Strict):
    """The `displaced` mode's relief of this object (see `nmcompare.core.relief`)."""

    height_scale: Annotated[float, StrictType(), Field(gt=0, le=1e6)] | None = None
    """Multiplies the height the slopes imply (unset: 1, and the mesh's texels must all have
    one world size; set: the median texel size is used)."""
    resolution: Annotated[int, StrictType(), Field(ge=1, le=4096)] = 1
    """Texels per lattice step of the displaced mesh (1: one quad per texel)."""


class Object(Strict):
    mesh: str = "cube"
    """`cube` (built in) or a mesh file."""
    albedo: str | Albedo = (0.5, 0.5, 0.5)
    """An image (sRGB PNG/JPEG or linear EXR) or a linear [r, g, b], each in [0, 1]."""
    normal_map: str | NonNegVec3 | None = None
    """An image (raw, decoded as 2*rgb-1; PNG or float EXR) or a constant texel [r, g, b]."""
    normal_convention: Literal[NORMAL_CONVENTIONS] = "opengl"  # type: ignore[valid-type]
    normal_scale: Annotated[float, StrictType(), Field(ge=0, le=MAX_NORMAL_SCALE)] = 1.0
    """Multiplies the decoded x and y, as glTF's normalTexture.scale."""
    tangents: Literal[TANGENT_METHODS] = "mikktspace"  # type: ignore[valid-type]
    part: Annotated[int, StrictType(), Field(ge=0)] | None = None
    """Only this part of a mesh file: a glTF triangle primitive (instances counted, in
    reading order) or an OBJ `usemtl` material (in order of first use); None: all."""
    albedo_factor: Albedo = (1.0, 1.0, 1.0)
    """Multiplies the albedo, linear (glTF baseColorFactor, OBJ Kd)."""
    filter: Literal["bilinear", "nearest"] = "bilinear"
    """Texture filter for albedo and normal map (wrap mode: repeat)."""
    transform: Transform = Transform()
    relief: Relief = Relief()


class PointLight(Strict):
    type: Literal["point"]
    position: Vec3
    intensity: NonNegVec3 = (1.0, 1.0, 1.0)


class DirectionalLight(Strict):
    type: Literal["directional"]
    direction: Vec3
    """The direction the light travels in (from the light toward the scene)."""
    irradiance: NonNegVec3 = (1.0, 1.0, 1.0)

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, value):
        if sum(c * c for c in value) == 0:
            raise ValueError("the direction must not be the zero vector")
        return _float32_direction(value, "the direction")


class ConstantLight(Strict):
    type: Literal["constant"]
    radiance: NonNegVec3 = (1.0, 1.0, 1.0)


Light = Annotated[Union[PointLight, DirectionalLight, ConstantLight], Field(discriminator="type")]  # noqa: UP007


class Scene(Strict):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")] = "scene"
    camera: Camera = Camera()

    @field_validator("camera", mode="before")
    @classmethod
    def _auto_camera(cls, value):
        return {"auto": True} if value == "auto" else value

    render: Render = Render()
    objects: Annotated[list[Object], Field(min_length=1)]
    lights: list[Light] = []
    modes: Annotated[list[Literal[MODES]], Field(min_length=1)] = list(DEFAULT_MODES)  # type: ignore[valid-type]
    mitsuba: MitsubaNormalmap = MitsubaNormalmap()

    @field_validator("name")
    @classmethod
    def _file_stem(cls, value):
        if len(value) > MAX_NAME_LENGTH:
            raise ValueError(
                f"a name may have at most {MAX_NAME_LENGTH} characters (it has {len(value)}), "
                "so that <name>.validate.<mode>.png and its temporary file fit the 255-byte "
                "limit on file names; shorten it"
            )
        if value.startswith("."):
            raise ValueError(
                "a name must not start with '.' (its outputs would be hidden files, or '.' "
                "and '..' name folders); start it with a letter or digit"
            )
        return value

    @field_validator("modes")
    @classmethod
    def _unique(cls, value):
        if len(set(value)) != len(value):
            raise ValueError("each mode may be listed once")
        return value


_LIGHT_TYPES = {"point": PointLight, "directional": DirectionalLight, "constant": ConstantLight}


class SceneConfig:
    """A validated scene plus where it came from, with its paths resolved."""

    def __init__(self, scene: Scene, path: Path, text: str, notes: list[str] | None = None):
        self.scene = scene
        self.path = path
        self.text = text
        self.notes = notes or []
        """Things the reader changed that the user should hear about (the CLI prints them)."""

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def resolve(self, value: str) -> Path:
        """A path from the YAML, relative to the YAML file's folder."""
        return (self.base_dir / Path(value).expanduser()).resolve()


def load_config(path: str | Path) -> SceneConfig:
    """Read, parse and validate a scene file; every problem is a one-sentence UserError.

    A `path` that is not a file but names a packaged scene (`cube`, `mirrored`,
    `hard/degenerate_uv`: `nmcompare.data`) reads that scene.
    """
    path = Path(path)
    example = None if path.exists() else example_scene(str(path))
    path = example or path
    try:
        text = inputs.read_regular(path, limit=MAX_SCENE_BYTES).decode("utf-8")
    except FileNotFoundError:
        raise UserError(
            f"{path}: no such scene file (resolved to {path.resolve()}); the packaged scenes "
            f"are {', '.join(example_names())}."
        ) from None
    except inputs.NotRegular as err:
        raise UserError(
            f"{path}: the scene file is {err.kind}, not a regular file; pass a .yaml file."
        ) from None
    except inputs.TooLarge:
        raise UserError(
            f"{path}: the scene file is larger than {MAX_SCENE_BYTES // 1024} KiB, the limit "
            "for a scene file; keep meshes and textures in their own files."
        ) from None
    except UnicodeDecodeError as err:
        raise UserError(
            f"{path}: the scene file is not UTF-8 text (byte {err.start}); save it as UTF-8."
        ) from None
    except OSError as err:
        raise UserError(f"{path}: cannot read the scene file ({err.strerror or err}).") from None
    return parse_config(text, path)


def parse_config(text: str, path: str | Path = "<string>") -> SceneConfig:
    path = Path(path)
    try:
        _check_structure(text, path)
        loader = _UniqueKeyLoader(text)  # a SafeLoader subclass
        try:
            root = loader.get_single_node()
            data = loader.construct_document(root) if root is not None else None
        finally:
            loader.dispose()
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise UserError(f"{path}{where}: YAML error: {cut(problem)}; fix the YAML.") from None
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise UserError(f"{path}: YAML error: {cut(err)}; fix the YAML.") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: a scene file must be a mapping of keys such as 'objects:'.")
    try:
        scene = Scene.model_validate(data)
    except ValidationError as err:
        raise UserError(_describe(err, path, root)) from None
    config = SceneConfig(scene, path.resolve() if path.name != "<string>" else path, text)
    _merge_constant_lights(config)
    _check_files(config, root)
    return config


def _merge_constant_lights(config: SceneConfig) -> None:
    """Mitsuba takes one environment emitter per scene; constant lights add, so several
    become one with the summed radiance (the same light), in the first one's place."""
    lights = config.scene.lights
    constant = [i for i, light in enumerate(lights) if light.type == "constant"]
    if len(constant) < 2:
        return
    total = tuple(float(sum(lights[i].radiance[c] for i in constant)) for c in range(3))
    if max(total) > MAX_COLOR:
        raise UserError(
            f"{config.path}: lights: the constant lights sum to radiance {list(total)}, over "
            f"{sci_text(MAX_COLOR)} (Mitsuba works in float32); lower their radiance."
        )
    merged = ConstantLight(type="constant", radiance=total)
    config.scene.lights = [
        merged if i == constant[0] else light
        for i, light in enumerate(lights)
        if i == constant[0] or light.type != "constant"
    ]
    listed = ", ".join(f"lights[{i}]" for i in constant)
    config.notes.append(
        f"{config.path}: {listed} are constant lights, and Mitsuba takes one environment "
        f"emitter, so they are rendered as one with their summed radiance "
        f"{[round(c, 6) for c in total]} (the same light)."
    )


def _check_structure(text: str, path: Path) -> None:
    """Refuse nesting deeper than MAX_NESTING (PyYAML's composer recurses, so 10,000
    brackets are a RecursionError) and aliases that would expand to more than
    MAX_ALIAS_NODES nodes (an alias bomb: minutes, gigabytes and a 17 MB message), from
    PyYAML's event stream, which is read without recursion. A file without aliases is
    limited only by its nesting."""
    depth = 0
    sizes: dict[str, int] = {}  # anchor -> nodes in its subtree, aliases expanded
    open_nodes: list[list] = []  # [anchor, nodes so far] per open collection
    added = 0

    def count(n: int) -> None:
        for entry in open_nodes:
            entry[1] += n

    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_NESTING:
                raise UserError(
                    f"{path}:{event.start_mark.line + 1}: the YAML nests more than "
                    f"{MAX_NESTING} levels deep (a scene needs 5); flatten it."
                )
            count(1)
            open_nodes.append([event.anchor, 0])
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
            anchor, n = open_nodes.pop()
            if anchor is not None:
                sizes[anchor] = n + 1
        elif isinstance(event, yaml.ScalarEvent):
            count(1)
            if event.anchor is not None:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.AliasEvent):
            n = sizes.get(event.anchor, 1)
            added += n
            count(n)
            if added > MAX_ALIAS_NODES:
                raise UserError(
                    f"{path}:{event.start_mark.line + 1}: YAML aliases (*name) expand to more "
                    f"than {MAX_ALIAS_NODES} values; write the values out or use fewer aliases."
                )


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.safe_load that refuses a key given twice in one mapping (PyYAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, str | int | float | bool):
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {quote(key)} is not a name", key_node.start_mark
                )
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {quote(key)} appears twice", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _check_files(config: SceneConfig, root) -> None:
    for i, obj in enumerate(config.scene.objects):
        for key in ("mesh", "albedo", "normal_map"):
            value = getattr(obj, key)
            if not isinstance(value, str) or (key == "mesh" and value in BUILTIN_MESHES):
                continue
            if key != "mesh" and value == MATERIAL:
                if obj.mesh in BUILTIN_MESHES:
                    line = _line_of(root, ("objects", i, key))
                    raise UserError(
                        f"{config.path}{line}: objects[{i}].{key}: 'material' takes the "
                        "texture from a mesh file's material, and the built-in cube has none; "
                        "name an image file instead."
                    )
                continue
            resolved = config.resolve(value)
            what = inputs.describe_path(resolved)
            if what is not None:
                line = _line_of(root, ("objects", i, key))
                hint = f" or one of the built-in meshes: {', '.join(BUILTIN_MESHES)}"
                problem = (
                    "not found"
                    if what == "missing"
                    else f"is {what}"
                    if what.startswith("unreadable")
                    else f"is {what}, not a file"
                )
                raise UserError(
                    f"{config.path}{line}: objects[{i}].{key}: file {quote(value)} {problem} "
                    f"(resolved to {cut(resolved, 200)}); fix the path, which is relative to "
                    f"the scene file{hint if key == 'mesh' else ''}."
                )


def _describe(err: ValidationError, path: Path, root) -> str:
    """The most useful validation error as one sentence."""
    first = _most_useful(err.errors())
    raw_loc = first["loc"]
    loc = tuple(part for part in raw_loc if not _is_union_tag(part))
    where = _dotted(loc)
    line = _line_of(root, loc)
    kind = first["type"]
    if kind == "extra_forbidden":
        valid = _valid_keys(raw_loc[:-1])
        near = difflib.get_close_matches(cut(loc[-1], 200), valid, n=1, cutoff=0.5)
        suggestion = f"did you mean '{near[0]}'?" if near else f"valid keys: {', '.join(valid)}."
        parent = _dotted(loc[:-1]) or "the top level"
        return f"{path}{line}: unknown key '{cut(loc[-1])}' in {parent}; {suggestion}"
    if kind in ("missing", "too_short", "too_long") and loc and isinstance(loc[-1], int):
        loc, kind = loc[:-1], "length"
    if kind in ("too_short", "too_long", "length", "tuple_type") and _is_vector(loc):
        line = _line_of(root, loc)
        return f"{path}{line}: {_dotted(loc)} must be a list of 3 numbers, like [1.0, 2.0, 3.0]."
    if kind == "missing":
        return f"{path}{line}: '{where}' is required; add it (see docs/scene-files.md)."
    value = first.get("input")
    if kind == "union_tag_not_found":
        tags = "|".join(_LIGHT_TYPES)
        return f"{path}{line}: {where} has no 'type'; add type: {tags}."
    if kind == "union_tag_invalid":
        tags = ", ".join(f"'{t}'" for t in _LIGHT_TYPES)
        return (
            f"{path}{line}: {where}.type = {quote(value.get('type'))} is not valid; "
            f"use one of {tags}."
        )
    if any(_is_union_tag(part) for part in raw_loc) and loc[-1:] == ("max_depth",):
        return (
            f"{path}{line}: {where} = {quote(value)} is not valid; use 'auto' or an integer "
            f"from 1 to {MAX_DEPTH}."
        )
    message = first["msg"].removeprefix("Value error, ")
    if kind == "literal_error":
        message = message.replace("Input should be", "use")
    else:
        message = message.replace("Input should be", "it must be")
    message = message[0].lower() + message[1:]
    return f"{path}{line}: {where} = {quote(value)} is not valid; {message}."


def _most_useful(errors: list[dict]) -> dict:
    """An unknown key beats the 'missing' error it causes (a misspelt required key); for a
    value that may be a path or a vector, the branch matching what was written wins."""
    for error in errors:
        if error["type"] == "extra_forbidden":
            return error
    first = errors[0]
    if isinstance(first.get("input"), list):
        for error in errors:
            if any(isinstance(p, str) and p.startswith("tuple[") for p in error["loc"]):
                return error
    return first


def _is_vector(loc) -> bool:
    return bool(loc) and loc[-1] in (
        "origin", "target", "up", "translate", "rotate", "scale", "albedo", "normal_map",
        "position", "intensity", "direction", "irradiance", "radiance",
    )  # fmt: skip


def _is_union_tag(part) -> bool:
    """Parts pydantic adds to a location inside a union ('point', "literal['auto']", 'int')."""
    return isinstance(part, str) and (
        part in _LIGHT_TYPES
        or part in ("int", "str", "float", "tuple[float, float, float]")
        or part.startswith(("literal[", "function-", "constrained-", "nullable[", "tuple["))
    )


def _dotted(loc) -> str:
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _valid_keys(loc) -> list[str]:
    """Field names of the model found at `loc` (for "did you mean")."""
    model: type[BaseModel] = Scene
    for part in loc:
        if isinstance(part, int):
            continue
        if part in _LIGHT_TYPES:
            model = _LIGHT_TYPES[part]
            continue
        annotation = model.model_fields[part].annotation
        nested = _model_in(annotation)
        if nested is None:
            return []
        model = nested
    return list(model.model_fields)


def _model_in(annotation):
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _line_of(root, loc) -> str:
    """':LINE' of the YAML node at `loc` (the key's line for mappings), or '' if unknown."""
    node, key_node = root, None
    for part in loc:
        key_node = None
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if k.value == str(part):
                    node, key_node = v, k
                    break
            else:
                break
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if part >= len(node.value):
                break
            node = node.value[part]
        else:
            break
    target = key_node or node
    return f":{target.start_mark.line + 1}" if target is not None else ""
