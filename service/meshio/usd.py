"""Answers as USD stages (usd-core's `pxr`): USDZ packages and text (usda) layers.

Every stage has one root Xform, `/Root`, its default prim, under which the scene's nodes
come as Xforms (names made valid USD identifiers, the file's own kept as `displayName`
where they differ; each node's transform as one `xformOp:transform`) and each object as
a child of its node:

- a faced object is a UsdGeom Mesh over its *file vertices* (the points Blender and other
  importers count), with the file's own polygons (subdivisionScheme none), `normals` and
  `primvars:st` per point, or face-varying where a file vertex has several (st indexed,
  so that UV seams stay seams without splitting points), `primvars:displayColor`
  (linear RGB, as USD colours are) and the values as a vertex primvar (`primvars:noise`
  for the value, else the output's name: a float3 in the stage's world frame for the
  gradient);
- a point cloud is a UsdGeom Points prim with the same vertex primvars.

metersPerUnit is 1 (a mesh's units are taken for metres, as glTF does). USD's upAxis is Y
or Z: a +y or +z scene is written as it is with that upAxis, any other up (+x, -y, ...)
turned to +y by the root's transform (the writer's change, reported).

A bake (`textured_usdz_bytes`) adds one UsdPreviewSurface material, `/Root/Looks/noise`,
bound to every mesh: the baked PNG as diffuseColor and, with a normal map, the normal map
(raw colour space, scale 2 and bias -1) as its normal input; the PNGs travel inside the
USDZ package. A text layer cannot carry images, so bakes come as USDZ only. USD has no
tangent attribute: UsdPreviewSurface readers derive the normal map's frame from st
(Blender with MikkTSpace), the construction the bake's tangents follow
(`warp_kernels.tangents`).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from service.meshio.scene import Scene, rotation_between_up

ROOT = "/Root"
LAYER = "scene.usdc"  # a package's root layer, binary as ARKit asks
TEXTURES = {"noise": "textures/noise.png", "normal": "textures/normal.png"}
USD_UP = {"+y": "Y", "+z": "Z"}


def _pxr():
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

    return Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt


def up_axis(up: str) -> tuple[str, str]:
    """(USD upAxis, the up the stage's world is written in) for a scene's up axis: +y and
    +z as they are, any other axis turned to +y."""
    return (USD_UP[up], up) if up in USD_UP else ("Y", "+y")


def changes(scene: Scene) -> list[str]:
    """What writing the scene as USD changes: an up axis USD cannot name, turned to +y."""
    world_up = up_axis(scene.up)[1]
    if world_up == scene.up:
        return []
    return [f"up {scene.up} written as {world_up} (USD's upAxis is Y or Z)"]


class _Names:
    """Valid, unique USD prim names under each parent path."""

    def __init__(self):
        self.taken: dict[str, set[str]] = {}

    def child(self, parent: str, name: str) -> str:
        from pxr import Tf

        base = Tf.MakeValidIdentifier(name or "object")
        taken = self.taken.setdefault(parent, set())
        out, k = base, 1
        while out in taken:
            k += 1
            out = f"{base}_{k}"
        taken.add(out)
        return f"{parent}/{out}"


def _stage(scene: Scene):
    """(stage, root turn (3, 3), changes): an in-memory stage whose root Xform holds the
    turn from the scene's up to the stage's."""
    Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt = _pxr()
    stage = Usd.Stage.CreateInMemory("scene.usda")
    axis, world_up = up_axis(scene.up)
    UsdGeom.SetStageUpAxis(stage, axis)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    turn = rotation_between_up(scene.up, world_up)
    if world_up != scene.up:
        m = np.eye(4)
        m[:3, :3] = turn
        root.AddTransformOp().Set(_matrix(m))
    return stage, turn, changes(scene)


def _matrix(m: np.ndarray):
    """A column-vector (4, 4) transform as USD's row-vector Gf.Matrix4d."""
    from pxr import Gf

    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())


def _nodes(stage, scene: Scene, names: _Names) -> dict[int, str]:
    """The scene's hierarchy as Xforms under the root: {object index: its node's path}."""
    from pxr import UsdGeom

    where: dict[int, str] = {}

    def define(k: int, parent: str) -> None:
        node = scene.nodes[k]
        path = names.child(parent, node.name)
        xf = UsdGeom.Xform.Define(stage, path)
        _display_name(xf.GetPrim(), path, node.name)
        if not np.allclose(node.matrix, np.eye(4)):
            xf.AddTransformOp().Set(_matrix(node.matrix))
        if node.obj is not None:
            where[node.obj] = path
        for c in node.children:
            define(c, path)

    for r in scene.roots:
        define(r, ROOT)
    return where


def _display_name(prim, path: str, name: str) -> None:
    if name and path.rsplit("/", 1)[-1] != name:
        prim.SetDisplayName(name)


def _weld(vertex: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(file vertices used, point of each split vertex, a split vertex of each point)."""
    used, point = np.unique(vertex, return_inverse=True)
    point = point.reshape(-1)
    first = np.empty(len(used), dtype=np.int64)
    first[point[::-1]] = np.arange(len(point))[::-1]
    return used, point, first


def _vertex_primvars(prim, primvars: dict[str, np.ndarray], colors: np.ndarray | None) -> None:
    """Per-point primvars: float or float3 arrays, and displayColor (linear RGB)."""
    from pxr import Sdf, UsdGeom, Vt

    api = UsdGeom.PrimvarsAPI(prim)
    vertex = UsdGeom.Tokens.vertex
    if colors is not None:
        pv = api.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, vertex)
        pv.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(colors, dtype=np.float32)))
    for name, values in primvars.items():
        v = np.ascontiguousarray(values, dtype=np.float32)
        if v.ndim == 2:
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.Float3Array, vertex)
            pv.Set(Vt.Vec3fArray.FromNumpy(v))
        else:
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, vertex)
            pv.Set(Vt.FloatArray.FromNumpy(v))


def _extent(points: np.ndarray):
    from pxr import Vt

    if not len(points):
        return Vt.Vec3fArray.FromNumpy(np.zeros((2, 3), dtype=np.float32))
    return Vt.Vec3fArray.FromNumpy(
        np.stack([points.min(axis=0), points.max(axis=0)]).astype(np.float32)
    )


def write_mesh(
    stage,
    path: str,
    *,
    positions: np.ndarray,
    vertex: np.ndarray,
    sizes: np.ndarray,
    corners: np.ndarray,
    normals: np.ndarray | None,
    uvs: np.ndarray | None,
    per_file_vertex: dict[str, np.ndarray],
    colors: np.ndarray | None,
):
    """A UsdGeom Mesh at `path` over the file vertices of split vertices.

    positions (S, 3), vertex (S,) the file vertex of each split vertex; sizes (P,) and
    corners (sum sizes,) polygons over the split vertices; normals (S, 3) and uvs (S, 2)
    per split vertex (face-varying in the file, st indexed, where a file vertex has
    several split vertices; else per point); per_file_vertex {primvar: (V,) or (V, 3)}
    and colors (V, 3) indexed by file vertex.
    """
    from pxr import Sdf, UsdGeom, Vt

    used, point, first = _weld(vertex)
    mesh = UsdGeom.Mesh.Define(stage, path)
    p = np.ascontiguousarray(positions[first], dtype=np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p))
    mesh.CreateExtentAttr(_extent(p))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(sizes, dtype=np.int32)))
    fvi = np.ascontiguousarray(point[corners], dtype=np.int32)
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(fvi))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    # one split vertex a point (PLY, glTF, STL, OFF): normals and st per point, a sixth
    # of a triangle mesh's corner data and no index array (usdc's slowest part to write)
    per_point = len(used) == len(vertex)
    how = UsdGeom.Tokens.vertex if per_point else UsdGeom.Tokens.faceVarying
    if normals is not None:
        n = normals[first] if per_point else normals[corners]
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(n, dtype=np.float32)))
        mesh.SetNormalsInterpolation(how)
    if uvs is not None:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, how)
        values = uvs[first] if per_point else uvs
        st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(values, dtype=np.float32)))
        if not per_point:
            st.SetIndices(Vt.IntArray.FromNumpy(np.ascontiguousarray(corners, dtype=np.int32)))
    _vertex_primvars(
        mesh.GetPrim(),
        {k: v[used] for k, v in per_file_vertex.items()},
        None if colors is None else colors[used],
    )
    return mesh


def write_points(stage, path: str, positions, per_point: dict, colors) -> None:
    """A UsdGeom Points prim (a point cloud) with per-point primvars."""
    from pxr import UsdGeom, Vt

    pts = UsdGeom.Points.Define(stage, path)
    p = np.ascontiguousarray(positions, dtype=np.float32)
    pts.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p))
    pts.CreateExtentAttr(_extent(p))
    _vertex_primvars(pts.GetPrim(), per_point, colors)


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    from service.meshio.writers import srgb_to_linear

    return srgb_to_linear(c)


def _rgb(colors: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(colors, dtype=np.float64), 0.0, 1.0)
    return np.repeat(c[:, None], 3, axis=1) if c.ndim == 1 else c


def usd_bytes(
    scene: Scene,
    values: np.ndarray,
    colors: np.ndarray,
    *,
    name: str = "noise",
    package: bool = True,
):
    """(USDZ or usda bytes, changes made on the way out) of a scene with per-file-vertex
    `values` ((V,), or (V, 3) world-space vectors, turned with the root) as the primvar
    `name`; colors : (V,) grey or (V, 3) RGB in [0, 1], display sRGB (written linear)."""
    from service.meshio.writers import object_normals

    stage, turn, changes = _stage(scene)
    values = np.asarray(values)
    if values.ndim == 2:
        values = values @ turn.T
    linear = _srgb_to_linear(_rgb(colors))
    names = _Names()
    where = _nodes(stage, scene, names)
    for k, obj in enumerate(scene.objects):
        path = names.child(where.get(k, ROOT), obj.name)
        if len(obj.triangles):
            prim = write_mesh(
                stage,
                path,
                positions=obj.positions,
                vertex=obj.vertex,
                sizes=obj.polygon_sizes,
                corners=obj.polygon_corners,
                normals=object_normals(scene, obj),
                uvs=obj.uvs,
                per_file_vertex={name: values},
                colors=linear,
            ).GetPrim()
        else:
            write_points(stage, path, obj.positions, {name: values[obj.vertex]},
                         linear[obj.vertex])  # fmt: skip
            prim = stage.GetPrimAtPath(path)
        _display_name(prim, path, obj.name)
    return (package_bytes(stage, {}) if package else text_bytes(stage)), changes


def text_bytes(stage) -> bytes:
    """The stage's root layer as usda text (written to a file and read back: one copy of
    the text, where ExportToString holds it as a C++ string, a str and bytes at once)."""
    with tempfile.TemporaryDirectory(prefix="gabortex-usd-") as tmp:
        path = os.path.join(tmp, "scene.usda")
        if not stage.GetRootLayer().Export(path):
            raise RuntimeError("USD failed writing the stage's layer")
        with open(path, "rb") as f:
            return f.read()


# the modification time every file of a package is stamped with: USD's zip writer records
# each file's own, so files written for each answer made its bytes change every 2 seconds
# (the zip's resolution); 2000-01-01 UTC is a valid zip date in every time zone
PACKAGE_MTIME = 946_684_800


def package_bytes(stage, files: dict[str, bytes]) -> bytes:
    """A USDZ package: the stage's root layer as binary usdc first, then `files` (package
    paths the layer's assets name), stored 64-byte aligned by USD's own zip writer, each
    with the same time (`PACKAGE_MTIME`), so that one request gives the same bytes."""
    from pxr import Sdf

    with tempfile.TemporaryDirectory(prefix="gabortex-usd-") as tmp:
        layer_path = os.path.join(tmp, LAYER)
        if not stage.GetRootLayer().Export(layer_path):
            raise RuntimeError("USD failed writing the stage's layer")
        written = [(layer_path, LAYER)]
        for name, data in files.items():
            local = os.path.join(tmp, *name.split("/"))
            os.makedirs(os.path.dirname(local), exist_ok=True)
            with open(local, "wb") as f:
                f.write(data)
            written.append((local, name))
        out = os.path.join(tmp, "scene.usdz")
        writer = Sdf.ZipFileWriter.CreateNew(out)
        for local, name in written:
            os.utime(local, (PACKAGE_MTIME, PACKAGE_MTIME))
            writer.AddFile(local, name)
        if not writer.Save():
            raise RuntimeError("USD failed writing the package")
        with open(out, "rb") as f:
            return f.read()


def _material(stage, normal: bool):
    """The bake's UsdPreviewSurface: base colour the noise texture (sRGB), the normal map
    (raw, [0, 1] to [-1, 1] by scale 2 and bias -1) as its normal, st from `primvars:st`."""
    from pxr import Sdf, UsdShade

    looks = f"{ROOT}/Looks"
    stage.DefinePrim(looks, "Scope")
    material = UsdShade.Material.Define(stage, f"{looks}/noise")
    base = material.GetPath()
    surface = UsdShade.Shader.Define(stage, base.AppendChild("surface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
    material.CreateSurfaceOutput().ConnectToSource(
        surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    )
    reader = UsdShade.Shader.Define(stage, base.AppendChild("st"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    def texture(name: str, raw: bool):
        tex = UsdShade.Shader.Define(stage, base.AppendChild(name))
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(TEXTURES[name])
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw" if raw else "sRGB")
        for wrap in ("wrapS", "wrapT"):
            tex.CreateInput(wrap, Sdf.ValueTypeNames.Token).Set("repeat")
        return tex

    noise = texture("noise", raw=False)
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        noise.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    )
    if normal:
        nmap = texture("normal", raw=True)
        nmap.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set((2.0, 2.0, 2.0, 1.0))
        nmap.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set((-1.0, -1.0, -1.0, 0.0))
        surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
            nmap.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        )
    return material


def textured_usdz_bytes(
    scene: Scene, parts: dict, png: bytes, normal_png: bytes | None = None
) -> tuple[bytes, list[str]]:
    """(USDZ of the scene's objects wearing the baked texture (and normal map), changes).

    parts : {object index: (positions (S', 3) object space, triangles (T, 3), uvs (S', 2)
    OpenGL-style, normals (S', 3) object space, vertex (S',) the file vertex of each)};
    the meshes are welded by file vertex, their UVs and normals face-varying. Objects not
    in `parts` (point clouds) are left out; their nodes stay.
    """
    from pxr import UsdShade

    stage, _, changes = _stage(scene)
    names = _Names()
    names.child(ROOT, "Looks")  # the material's scope keeps its name
    where = _nodes(stage, scene, names)
    material = _material(stage, normal_png is not None)
    for k, (positions, triangles, uvs, normals, vertex) in parts.items():
        obj = scene.objects[k]
        path = names.child(where.get(k, ROOT), obj.name)
        tri = np.asarray(triangles)
        mesh = write_mesh(
            stage,
            path,
            positions=positions,
            vertex=vertex,
            sizes=np.full(len(tri), 3, dtype=np.int32),
            corners=tri.reshape(-1),
            normals=normals,
            uvs=uvs,
            per_file_vertex={},
            colors=None,
        )
        _display_name(mesh.GetPrim(), path, obj.name)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    files = {TEXTURES["noise"]: png}
    if normal_png is not None:
        files[TEXTURES["normal"]] = normal_png
    return package_bytes(stage, files), changes
