"""The extension's settings: the service in the preferences, the noise preset on the scene.

The server URL and API key are add-on preferences, kept in Blender's user preferences and
never in a .blend; the key is a PASSWORD property (drawn as dots). The preset's noise
fields are not written here: they are made from the service's own schema (`/v1/info` and
`/openapi.json`, as the designer page makes its controls) when the extension first talks
to the service, with the schema's defaults and bounds.
"""

from __future__ import annotations

from typing import Any

import bpy
import httpx
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import core

PREFIX = "noise_"  # the preset's schema-made fields, apart from its own settings
# every output the Output menu may offer, its index the number Blender stores (so that a
# stored choice keeps its meaning as the menu's items change with the noise type)
OUTPUTS = ("value", "quadrature", "phase", "intensity", "sine", "square", "sawtooth", "gradient")

# what the service said about itself: {"info", "specs"}, filled by `load_schema`
SCHEMA: dict[str, Any] = {}


def addon_prefs(context=None) -> GabortexPreferences:
    context = context or bpy.context
    return context.preferences.addons[__package__].preferences


def client(context=None, timeout: float = 60.0):
    """A `gabortex_client.Client` for the service the preferences name."""
    from gabortex_client import Client

    prefs = addon_prefs(context)
    return Client(prefs.url or None, api_key=prefs.api_key or None, timeout=timeout)


def fetch_schema(gt) -> tuple[dict[str, Any], list[core.FieldSpec]]:
    """`/v1/info` and the preset's fields from the OpenAPI schema (any thread)."""
    info = gt.info()
    response = httpx.get(gt.base_url + "/openapi.json", timeout=gt.timeout)
    response.raise_for_status()
    return info, core.preset_fields(response.json(), info)


def define_preset(info: dict[str, Any], specs: list[core.FieldSpec]) -> None:
    """Make the preset's noise fields from the schema (main thread). Values already set
    on a scene survive: Blender keeps them by name."""
    SCHEMA.update(info=info, specs=specs)
    for spec in specs:
        o = spec.options
        desc = o.get("description", "")
        if spec.kind == "enum":
            items = [(str(v), str(v), "") for v in o["items"]]
            prop = EnumProperty(
                name=spec.name,
                items=items,
                default=str(o["default"]),
                update=_keep_output_valid if spec.name == "type" else None,
            )
        elif spec.kind == "float":
            prop = FloatProperty(
                name=spec.name, description=desc, default=o["default"], **_bounds(o)
            )
        elif spec.kind == "int":
            prop = IntProperty(name=spec.name, description=desc, default=o["default"], **_bounds(o))
        elif spec.kind == "bool":
            prop = BoolProperty(name=spec.name, description=desc, default=o["default"])
        elif spec.kind == "vector":
            prop = FloatVectorProperty(
                name=spec.name, description=desc, size=o["size"], default=o["default"]
            )
        else:
            prop = StringProperty(name=spec.name, description=desc, default=o["default"])
        setattr(GabortexPreset, PREFIX + spec.name, prop)


def outputs_for(kind: str | None, mode: str) -> list[str]:
    """The outputs `/v1/info` lists for the noise type `kind` in `mode` (every one of
    `OUTPUTS` until the service has been asked, or for a type it does not list)."""
    listed = SCHEMA.get("info", {}).get("outputs", {}).get(kind or "", {}).get(mode)
    if listed is None:
        return list(OUTPUTS)
    return [o for o in OUTPUTS if o in listed] + [o for o in listed if o not in OUTPUTS]


def _noise_type(preset) -> str | None:
    return getattr(preset, PREFIX + "type", None)


def _output_number(output: str) -> int:
    """What Blender stores for `output`: its index in OUTPUTS, or past them for an output
    of a newer service (numbered in the order this session met them)."""
    if output in OUTPUTS:
        return OUTPUTS.index(output)
    return len(OUTPUTS) + _NEWER_OUTPUTS.setdefault(output, len(_NEWER_OUTPUTS))


_NEWER_OUTPUTS: dict[str, int] = {}
# Blender keeps no reference to what an items callback returns: held here
_OUTPUT_ITEMS: dict[tuple, list] = {}


def output_items(preset, context) -> list[tuple]:
    """The Output menu: the outputs of the preset's noise type and mode."""
    key = (_noise_type(preset), preset.mode)
    outputs = outputs_for(*key)
    if key not in _OUTPUT_ITEMS or [i[0] for i in _OUTPUT_ITEMS[key]] != outputs:
        _OUTPUT_ITEMS[key] = [(o, o, "", _output_number(o)) for o in outputs]
    return _OUTPUT_ITEMS[key]


def output_of(preset) -> str:
    """The preset's output where its noise type and mode have it, else "value" (a choice
    made for another type stays stored, but is not sent)."""
    value = preset.output
    return value if value in outputs_for(_noise_type(preset), preset.mode) else "value"


def _keep_output_valid(preset, context) -> None:
    """The type or mode changed: an output it does not have falls back to "value"."""
    if output_of(preset) != preset.output:
        preset.output = "value"


def _bounds(options: dict[str, Any]) -> dict[str, Any]:
    return {k: options[k] for k in ("min", "max") if k in options}


def preset_values(preset) -> dict[str, Any]:
    """The preset's noise fields by schema name (main thread)."""
    out = {}
    for spec in SCHEMA.get("specs", []):
        value = getattr(preset, PREFIX + spec.name, None)
        out[spec.name] = tuple(value) if spec.kind == "vector" else value
    return out


def set_preset(preset, noise: dict[str, Any]) -> None:
    """The preset from a noise dict (a designer link's); an unknown field is an error."""
    specs = {s.name: s for s in SCHEMA.get("specs", [])}
    unknown = sorted(set(noise) - set(specs))
    if unknown:
        raise ValueError(f"designer link: fields this service does not have: {unknown}")
    for spec in specs.values():  # a link holds only what differs from the defaults
        value = noise.get(spec.name, spec.options.get("default"))
        if spec.kind == "text":
            value = value if isinstance(value, str) else core.format_numbers(value)
        elif spec.kind == "enum":
            value = str(value)
        setattr(preset, PREFIX + spec.name, value)


def info_lines(info: dict[str, Any]) -> list[str]:
    """What Test connection shows: version, devices, auth and the main limits."""
    limits = info.get("limits", {})
    keys = ("max_image_pixels", "max_vertices", "max_impulses", "max_octaves", "max_jobs")
    return [
        f"gabortex {info.get('version')} on {', '.join(info.get('devices', []))}"
        f" (auth {info.get('auth')}{'' if info.get('ready') else ', loading'})",
        ", ".join(f"{k} {limits[k]}" for k in keys if k in limits),
    ]


class GabortexPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    url: StringProperty(
        name="Server URL", default="http://127.0.0.1:8000", description="The gabortex service"
    )
    api_key: StringProperty(
        name="API key",
        subtype="PASSWORD",
        description="Sent as Authorization: Bearer (kept in the preferences, not the .blend)",
    )

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "url")
        col.prop(self, "api_key")
        col.operator("gabortex.test_connection", icon="URL")
        for line in SCHEMA.get("info_lines", []):
            col.label(text=line)


class GabortexPreset(bpy.types.PropertyGroup):
    """The scene's noise preset and the operators' settings (noise fields: `define_preset`)."""

    space: EnumProperty(
        name="Space",
        items=[
            ("OBJECT", "Object", "The noise moves with each object (its own coordinates)"),
            ("WORLD", "World", "The noise stays in the world: continuous across objects"),
        ],
    )
    mode: EnumProperty(
        name="Mode",
        items=[("solid", "Solid", "3-D noise"), ("surface", "Surface", "Along the surface")],
        update=_keep_output_valid,
    )
    output: EnumProperty(
        name="Output",
        items=output_items,
        default=0,
        description="What Vertex values evaluate (the outputs the noise type has)",
    )
    resolution: IntProperty(name="Resolution", default=1024, min=1, max=8192)
    normal_strength: FloatProperty(
        name="Normal map", default=0.0, min=0.0, description="Height scale; 0: no normal map"
    )
    udim: BoolProperty(
        name="UDIM tiles",
        default=False,
        description="Bake one texture per UDIM tile the UVs use, as one tiled image",
    )
    pack: BoolProperty(
        name="Pack images", default=True, description="Pack into the .blend, else save beside it"
    )
    designer_link: StringProperty(
        name="Designer link", description="The designer page's link to its state"
    )


CLASSES = (GabortexPreferences, GabortexPreset)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.gabortex = PointerProperty(type=GabortexPreset)


def unregister() -> None:
    del bpy.types.Scene.gabortex
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    SCHEMA.clear()
