"""The sidebar panels: the same one in the 3D view and in the shader editor."""

from __future__ import annotations

import bpy

from . import props, runner


def draw_panel(layout, context) -> None:
    preset = context.scene.gabortex
    specs = props.SCHEMA.get("specs")
    col = layout.column(align=True)
    if not specs:
        col.label(text="Connect to load the service's noise settings")
        col.operator("gabortex.test_connection", icon="URL")
        return
    for spec in specs:
        col.prop(preset, props.PREFIX + spec.name)
    box = layout.box()
    box.prop(preset, "designer_link", text="")
    box.operator("gabortex.apply_link", icon="PASTEDOWN")
    col = layout.column()
    for name in ("space", "mode", "output", "resolution", "normal_strength", "udim", "pack"):
        col.prop(preset, name)
    row = layout.row(align=True)
    row.operator("gabortex.bake", icon="TEXTURE")
    row.operator("gabortex.vertex_values", icon="VERTEXSEL")
    layout.operator("gabortex.preview", icon="RENDER_STILL")
    if runner.TASKS:
        task = runner.TASKS[-1]
        text = task.message or f"{task.label}: {task.state} {100 * task.fraction:.0f} %"
        layout.label(text=text, icon="ERROR" if task.error else "INFO")


class GABORTEX_PT_view3d(bpy.types.Panel):
    bl_label = "Gabortex"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Gabortex"

    def draw(self, context):
        draw_panel(self.layout, context)


class GABORTEX_PT_shader(bpy.types.Panel):
    bl_label = "Gabortex"
    bl_space_type = "NODE_EDITOR"
    bl_region_type = "UI"
    bl_category = "Gabortex"

    @classmethod
    def poll(cls, context):
        return getattr(context.space_data, "tree_type", "") == "ShaderNodeTree"

    def draw(self, context):
        draw_panel(self.layout, context)


CLASSES = (GABORTEX_PT_view3d, GABORTEX_PT_shader)
