"""The shading modes: one module per mode, one registry every command reads.

A mode declares what it is (`Mode`): how an object is shaded in it, whether it uses the
normal map at all, whether its mapped normal goes through a tangent frame (so that
`validate` applies), and whether it renders other geometry than the mesh (the effect plan
must not trust the mesh's convexity then). Adding a mode is one new module that defines
`MODE` and one line in `_MODULES`.
"""

from __future__ import annotations

from importlib import import_module

from nmcompare.core.errors import UserError
from nmcompare.modes.base import Mode, Shading

_MODULES = ("flat", "no_tangent", "mitsuba", "tbn", "microfacet", "displaced")  # display order

REGISTRY: dict[str, Mode] = {
    mode.name: mode for mode in (import_module(f".{m}", __name__).MODE for m in _MODULES)
}
NAMES: tuple[str, ...] = tuple(REGISTRY)
"""Every mode name, in display order (the YAML `modes` list and `--modes` accept these)."""
DEFAULT_MODES: tuple[str, ...] = tuple(n for n, m in REGISTRY.items() if m.in_default)
"""The modes a scene file without a `modes` list renders."""
TANGENT_MODES: tuple[str, ...] = tuple(n for n, m in REGISTRY.items() if m.tangent_frame)
"""Modes whose mapped normal goes through a tangent frame (`validate` checks these)."""


def get(name: str) -> Mode:
    """The `Mode` called `name` (KeyError if there is none; `parse_list` checks user input)."""
    return REGISTRY[name]


__all__ = ["DEFAULT_MODES", "NAMES", "REGISTRY", "TANGENT_MODES", "Mode", "Shading", "get"]


def parse_list(text: str, allowed=NAMES, where: str = "") -> list[str]:
    """`--modes a,b` as a list: each one of `allowed`, each once, at least one. `where`
    names what the flag is for (" (for scene.yaml)"), so the sentence points at it."""

    choices = ", ".join(allowed)
    modes = [m.strip() for m in text.split(",") if m.strip()]
    for mode in modes:
        if mode not in allowed:
            raise UserError(
                f"--modes: unknown mode '{mode}'{where}; use a comma-separated list of {choices}."
            )
        if modes.count(mode) > 1:  # the same rule as the YAML's `modes`
            raise UserError(f"--modes lists '{mode}' twice{where}; each mode may be listed once.")
    if not modes:
        raise UserError(f"--modes is empty{where}; use a comma-separated list of {choices}.")
    return modes
