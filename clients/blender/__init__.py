"""Gabortex for Blender: a gabortex service's filtered noise on the selected objects.

Bake (the texture and its normal map wired into the material; an object without UVs
unwrapped by the service, UDIM tiles as one tiled image), Vertex values (any output of the
noise type as attributes) and Preview render (from the active camera), with the noise
preset made from the service's schema. The work is the service's: requests through the
bundled `gabortex_client`, long ones as jobs followed in a thread (`runner`).
"""

from __future__ import annotations

import bpy

from . import ops, props, ui

CLASSES = (*ops.CLASSES, *ui.CLASSES)


def register() -> None:
    props.register()
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    props.unregister()
