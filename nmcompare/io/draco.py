"""KHR_draco_mesh_compression: a primitive's vertices and triangles decoded by DracoPy, the
optional extra `pip install 'nmcompare[draco]'` (seung-lab's wrapper of Google's Draco
decoder; a manylinux wheel, numpy its only requirement).

The extension (KhronosGroup/glTF, extensions/2.0/Khronos/KHR_draco_mesh_compression) puts
the compressed mesh in one bufferView and maps each glTF attribute name to the Draco
attribute's unique id; the primitive's accessors keep their count, type and componentType
but need no bufferView. Draco may reorder the vertices; its faces index the decoded
points consistently, so the decoded mesh replaces the accessors as a whole.
"""

from __future__ import annotations

import functools

import numpy as np

from nmcompare.io.parsed import BadFile, Unsupported

EXTENSION = "KHR_draco_mesh_compression"


@functools.cache
def decoder():
    """The DracoPy module, or None when the extra is not installed."""
    try:
        import DracoPy
    except ImportError:
        return None
    return DracoPy


def missing(required: bool) -> Unsupported:
    """The refusal of a Draco file (valid) when DracoPy is not installed."""
    how = "requires" if required else "uses, with no uncompressed copy of its meshes,"
    return Unsupported(
        f"is a valid glTF file, but it {how} Draco mesh compression ({EXTENSION}), which "
        "nmcompare decodes only with the optional DracoPy package",
        "install it with pip install 'nmcompare[draco]', or re-export the file without Draco "
        "compression",
    )


def decode(data: bytes, where: str):
    """The DracoMesh of one primitive's compressed bytes (`BadFile` if they do not decode)."""
    draco = decoder()
    try:
        return draco.decode(bytes(data))
    except Exception as exc:  # DracoPy raises plain Exception subclasses and ValueError
        raise BadFile(f"{where} does not decode as Draco ({type(exc).__name__}: {exc})") from None


def attribute(mesh, unique_id: int, where: str) -> np.ndarray:
    """The (N, k) values of the Draco attribute with `unique_id`."""
    found = mesh.get_attribute_by_unique_id(unique_id)
    if found is None or "data" not in found:
        raise BadFile(f"{where} names Draco attribute {unique_id}, which the data lacks")
    data = np.asarray(found["data"])
    return data.reshape(len(data), -1)


def faces(mesh) -> np.ndarray:
    return np.asarray(mesh.faces, dtype=np.int64).reshape(-1)
