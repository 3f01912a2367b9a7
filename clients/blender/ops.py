"""The operators: Test connection, Apply designer link, Bake, Vertex values, Preview.

The three on the selected objects read Blender's data on the main thread, hand the
requests to a `runner.Task` (renders and bakes always as the service's jobs, so that they
report progress and can be cancelled), and write the results from its `apply`. Invoked
from the UI they stay modal: the progress bar and the status bar follow the job, Esc
cancels it, everything else passes through to Blender. Run from a script (or Blender in
background mode) they start the task and return; `runner.TASKS[-1].drive()` finishes it.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import blend, core, props, runner


def _mesh_objects(context) -> list:
    objs = [o for o in context.selected_objects if o.type == "MESH"]
    if not objs:
        raise ValueError("select one or more mesh objects")
    return objs


def _ensure_schema(task, gt) -> None:
    """The preset's fields, fetched in the task's thread when this session has none
    yet, made on the main thread (until then the preset holds no noise fields, so the
    request's noise is the service's defaults)."""
    if "specs" not in props.SCHEMA:
        info, specs = props.fetch_schema(gt)
        task.later(lambda: props.define_preset(info, specs))


class GABORTEX_OT_test_connection(bpy.types.Operator):
    """Ask the service for /v1/info (device, version, limits) and load its noise schema"""

    bl_idname = "gabortex.test_connection"
    bl_label = "Test connection"

    def execute(self, context):
        try:
            with props.client(context, timeout=10.0) as gt:
                info, specs = props.fetch_schema(gt)
        except Exception as exc:
            self.report({"ERROR"}, core.problem_text(exc))
            return {"CANCELLED"}
        props.define_preset(info, specs)
        props.SCHEMA["info_lines"] = props.info_lines(info)
        self.report({"INFO"}, " | ".join(props.SCHEMA["info_lines"]))
        return {"FINISHED"}


class GABORTEX_OT_apply_link(bpy.types.Operator):
    """Set the preset from a designer page's "link to this state\""""

    bl_idname = "gabortex.apply_link"
    bl_label = "Apply designer link"

    def execute(self, context):
        preset = context.scene.gabortex
        try:
            if "specs" not in props.SCHEMA:
                with props.client(context, timeout=10.0) as gt:
                    props.define_preset(*props.fetch_schema(gt))
            props.set_preset(preset, core.designer_state(preset.designer_link))
        except Exception as exc:
            self.report({"ERROR"}, core.problem_text(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, "preset set from the designer link")
        return {"FINISHED"}


class _TaskOperator:
    """A long operator: `task(context)` builds the `runner.Task`; invoke follows it."""

    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return any(o.type == "MESH" for o in context.selected_objects)

    def _start(self, context):
        try:
            task = self.task(context)
        except Exception as exc:
            self.report({"ERROR"}, core.problem_text(exc))
            return None
        return runner.start(task, bpy.app.timers)

    def execute(self, context):
        return {"FINISHED"} if self._start(context) else {"CANCELLED"}

    def invoke(self, context, event):
        self._task = self._start(context)
        if self._task is None:
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        task = self._task
        if event.type == "ESC" and event.value == "PRESS":
            task.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        task.poll()  # the timer applies it too; whichever comes first
        wm = context.window_manager
        wm.progress_update(int(100 * task.fraction))
        if not task.finished:
            context.workspace.status_text_set(
                f"{task.label}: {task.state} {100 * task.fraction:.0f} % (Esc cancels)"
            )
            return {"PASS_THROUGH"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        self.report({"ERROR"} if task.error else {"INFO"}, task.message)
        return {"CANCELLED"} if task.error or task.cancelled.is_set() else {"FINISHED"}


def _job_progress(task: runner.Task, k: int, n: int):
    """A job's progress as the task's, object k of n."""
    return lambda job: task.progress((k + (job.progress or 0.0)) / n, job.state)


def _uploads(context, mesh_file):
    """What each selected object sends, read on the main thread: (name, file bytes, the
    transform to noise space or None), with the preset's noise values, its fields and a
    client for the thread."""
    preset = context.scene.gabortex
    world = preset.space == "WORLD"
    uploads = [
        (o.name, mesh_file(o), blend.matrix_of(o) if world else None)
        for o in _mesh_objects(context)
    ]
    values, specs = props.preset_values(preset), props.SCHEMA.get("specs") or []
    return uploads, values, specs, props.client(context)


def _per_object(label, uploads, values, specs, gt, request, apply) -> runner.Task:
    """A task over the selected objects (`_uploads`): its work, in the task's thread, asks
    for the preset's fields first, then calls request(task, k, name, data, noise) for each
    object k in turn (noise: the preset's noise params in its space), and hands
    [(name, result)] to `apply` on the main thread."""

    def work(task):
        with gt:
            _ensure_schema(task, gt)
            out = []
            for k, (name, data, m) in enumerate(uploads):
                noise = core.noise_params(values, specs, m)
                out.append((name, request(task, k, name, data, noise)))
            return out

    return runner.Task(label, work, apply)


def _as_job(task, gt, k, n, submit, mesh, noise, **fields):
    """`submit` (gt.render or gt.bake) for object k of n as the service's job, followed
    to its result: the task names the job (so that cancelling reaches it) and reports its
    progress."""
    job = submit(mesh, noise, as_job=True, wait=False, up=core.Z_UP, **fields)
    task.following(gt, job.id)
    return gt.wait(job, progress=_job_progress(task, k, n))


def _bake_upload(obj, udim: bool) -> bytes:
    """What a bake sends for `obj`: its corners with their UVs of the active UV map, or,
    for an object without a UV map, its vertex mesh without UVs, for the service to
    unwrap (xatlas needs the shared vertices to find the charts). UDIM tiles come from
    the artist's UVs, so a UDIM bake needs a UV map."""
    if obj.data.uv_layers:
        return core.glb_bytes([blend.corner_mesh(obj)])
    if udim:
        raise ValueError(f"{obj.name}: UDIM tiles need a UV map (or bake without UDIM)")
    return core.glb_bytes([blend.vertex_mesh(obj)])


class GABORTEX_OT_bake(_TaskOperator, bpy.types.Operator):
    """Bake the noise into each selected object's UVs and wire it into its material (an
    object without a UV map gets the service's unwrap as the UV map "gabortex")"""

    bl_idname = "gabortex.bake"
    bl_label = "Bake"

    def task(self, context):
        preset = context.scene.gabortex
        udim = preset.udim
        uploads, values, specs, gt = _uploads(context, lambda o: _bake_upload(o, udim))
        unwrap = {o.name for o in _mesh_objects(context) if not o.data.uv_layers}
        mode, resolution = preset.mode, preset.resolution
        strength, pack = preset.normal_strength or None, preset.pack

        def bake_one(task, k, name, glb, noise):
            """{"noise": image, "normal": image or absent, "uvs": (T, 3, 2) or None}: an
            image is a PNG's bytes, or {UDIM: PNG bytes} for a UDIM bake."""
            fields = dict(mode=mode, resolution=resolution, normal_map=strength, mesh_format="glb")
            if udim:
                baked = _as_job(task, gt, k, len(uploads), gt.bake, glb, noise, udim=True, **fields)
                return {**core.udim_tiles(baked.files()), "uvs": None}
            baked = _as_job(task, gt, k, len(uploads), gt.bake, glb, noise, glb=True, **fields)
            uvs = None
            if name in unwrap:  # the answer's triangle t is the upload's triangle t
                meshes = core.glb_meshes(baked)
                if len(meshes) != 1 or meshes[0].uvs is None:
                    raise ValueError(f"{name}: the answer holds no unwrapped mesh")
                uvs = meshes[0].uvs[meshes[0].triangles]
            return {**core.glb_images(baked), "uvs": uvs}

        def apply(results):
            objs = [(bpy.data.objects[name], r) for name, r in results]
            for obj, r in objs:  # checked for all before any is written
                if r["uvs"] is not None and len(r["uvs"]) != len(blend.loop_triangle_loops(obj)):
                    raise ValueError(f"{obj.name}: the mesh changed while it baked; bake again")
            store = blend.store_tiles if udim else blend.store_image
            ext = () if udim else (".png",)
            for obj, r in objs:
                if r["uvs"] is not None:
                    blend.set_uv_map(obj, blend.UV_MAP, r["uvs"])
                noise = store(f"{obj.name} gabortex", r["noise"], *ext, pack, True)
                normal = None
                if "normal" in r:
                    normal = store(f"{obj.name} gabortex normal", r["normal"], *ext, pack, True)
                blend.wire_bake(obj, noise, normal)
            unwrapped = sum(r["uvs"] is not None for _, r in objs)
            note = f", {unwrapped} unwrapped into the UV map '{blend.UV_MAP}'" if unwrapped else ""
            return f"baked {len(objs)} object(s){note}"

        return _per_object("Bake", uploads, values, specs, gt, bake_one, apply)


class GABORTEX_OT_vertex_values(_TaskOperator, bpy.types.Operator):
    """The noise (any output) at each selected object's vertices, as attributes"""

    bl_idname = "gabortex.vertex_values"
    bl_label = "Vertex values"

    def task(self, context):
        preset = context.scene.gabortex
        uploads, values, specs, gt = _uploads(
            context, lambda o: core.ply_bytes(blend.vertex_mesh(o))
        )
        output, mode = props.output_of(preset), preset.mode

        def values_at(task, k, name, ply, noise):
            task.progress(k / len(uploads), f"{name}")
            v = gt.vertices(
                ply,
                noise,
                mode=mode,
                output=output,
                mesh_format="ply",
                up=core.Z_UP,
            )
            return np.asarray(v, np.float32)

        def apply(results):
            for name, v in results:
                obj = bpy.data.objects[name]
                blend.set_vertex_values(obj, f"gabortex_{output}", v, core.display_colors(v))
            return f"{output} at the vertices of {len(results)} object(s)"

        return _per_object("Vertex values", uploads, values, specs, gt, values_at, apply)


class GABORTEX_OT_preview(_TaskOperator, bpy.types.Operator):
    """Render the selected objects wearing the noise from the active camera (their mesh
    is stored on the service once, and renders of the same mesh name it by id)"""

    bl_idname = "gabortex.preview"
    bl_label = "Preview render"

    def task(self, context):
        preset = context.scene.gabortex
        objs = _mesh_objects(context)
        cam, width, height = blend.active_camera(context.scene)
        fov = core.vertical_fov(cam.data.angle, cam.data.sensor_fit, width, height)
        camera = core.camera_params(blend.matrix_of(cam), fov, width, height)
        ply = core.ply_bytes(blend.world_mesh(objs))
        active = context.active_object if context.active_object in objs else objs[0]
        # the file is in world space: the noise goes back into the active object's own
        # space unless it lives in the world
        m = None if preset.space == "WORLD" else np.linalg.inv(blend.matrix_of(active))
        values, specs = props.preset_values(preset), props.SCHEMA.get("specs") or []
        mode = preset.mode
        gt = props.client(context)
        server = core.server_key(gt.base_url, props.addon_prefs(context).api_key)

        def work(task):
            with gt:
                _ensure_schema(task, gt)
                noise = core.noise_params(values, specs, m)

                def render(mesh, mesh_format):
                    fields = dict(mode=mode, camera=camera, mesh_format=mesh_format)
                    return _as_job(task, gt, 0, 1, gt.render, mesh, noise, **fields)

                # the same objects again send only the id of the copy the service keeps
                return core.PREVIEW_MESHES.send(gt, server, ply, "ply", render)

        def apply(png):
            blend.store_image("gabortex preview", png, ".png", True, False)
            return f"preview {width}x{height} in the image 'gabortex preview'"

        return runner.Task("Preview", work, apply)


CLASSES = (
    GABORTEX_OT_test_connection,
    GABORTEX_OT_apply_link,
    GABORTEX_OT_bake,
    GABORTEX_OT_vertex_values,
    GABORTEX_OT_preview,
)
