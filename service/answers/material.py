"""A bake's PBR material for its GLB: each channel a ramp of a baked noise's grey value.

The ramps read the grey value g = clamp(1/2 + v / (6 sigma), 0, 1) of the plain bake's
PNG, so that a ramp here is the colour ramp an artist would put on that grey texture.
Colours follow glTF: sRGB stops are decoded to linear RGB, mixed there (as shading mixes
light), and encoded back to sRGB in the 8-bit baseColorTexture; a constant base colour
is the linear baseColorFactor. Roughness, metallic and occlusion are linear data, packed
into one RGB texture (R occlusion, G roughness, B metallic), which glTF's
metallicRoughnessTexture (G, B) and occlusionTexture (R) both read.
"""

from __future__ import annotations

import json

import numpy as np

from service.meshio.writers import TexturedMaterial, srgb_to_linear

ROUGHNESS, METALLIC = 0.8, 0.0  # a plain bake's material


def noise_key(params) -> str:
    """The key of a channel's noise among a bake's noises: "" the bake's own, else the
    noise's parameters as canonical JSON (channels with equal noises share one bake)."""
    if params is None:
        return ""
    return json.dumps(params.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 encoding: linear RGB in [0, 1] to display sRGB."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


def scalar_ramp(g: np.ndarray, ramp) -> np.ndarray:
    """(H, W) values of a scalar ramp at grey values g: linear between stops, clamped."""
    xs = [s.x for s in ramp.stops]
    return np.interp(g, xs, [s.value for s in ramp.stops])


def color_ramp(g: np.ndarray, ramp) -> np.ndarray:
    """(H, W, 3) linear RGB of a colour ramp at grey values g, mixed in linear RGB."""
    xs = [s.x for s in ramp.stops]
    linear = srgb_to_linear(np.array([s.color for s in ramp.stops], dtype=np.float64))
    return np.stack([np.interp(g, xs, linear[:, c]) for c in range(3)], axis=-1)


def textured_material(
    params, greys: dict[str, np.ndarray], noise_png: bytes, normal_png: bytes | None, encode
) -> TexturedMaterial:
    """The GLB's material from `params` (`MaterialParams`), the grey value of each baked
    noise by `noise_key`, the plain bake's grey PNG (the base colour when none is given),
    the normal map's PNG, and `encode((H, W, C) uint8) -> PNG bytes`."""
    m = TexturedMaterial(
        base_color=noise_png,
        normal=normal_png,
        roughness_factor=ROUGHNESS,
        metallic_factor=METALLIC,
    )
    base = params.base_color
    if base is not None and len(base.stops) == 1:
        (r, g, b) = srgb_to_linear(np.array(base.stops[0].color))
        m.base_color, m.base_color_factor = None, (float(r), float(g), float(b), 1.0)
    elif base is not None:
        srgb = linear_to_srgb(color_ramp(greys[""], base))
        m.base_color, m.base_color_name = encode(quantize8(srgb)), "base_color"
    channels = params.channels()
    varying = {k: c for k, c in channels.items() if len(c.stops) > 1}
    if "roughness" in channels:
        m.roughness_factor = float(channels["roughness"].stops[0].value)
    if "metallic" in channels:
        m.metallic_factor = float(channels["metallic"].stops[0].value)
    m.metallic_roughness_texture = bool({"roughness", "metallic"} & set(varying))
    m.occlusion_texture = "occlusion" in channels
    if not (m.metallic_roughness_texture or m.occlusion_texture):
        return m
    shape = greys[""].shape
    orm = np.ones((*shape, 3))
    for c, name in enumerate(("occlusion", "roughness", "metallic")):
        ramp = channels.get(name)
        if ramp is None or (name != "occlusion" and name not in varying):
            continue  # a constant roughness or metallic is its factor (the texture's 1)
        orm[..., c] = scalar_ramp(greys[noise_key(ramp.noise)], ramp)
    if m.metallic_roughness_texture:
        m.roughness_factor = m.metallic_factor = 1.0
        for name in ("roughness", "metallic"):
            if name in channels and name not in varying:
                setattr(m, name + "_factor", float(channels[name].stops[0].value))
        if "roughness" not in channels:
            orm[..., 1] = ROUGHNESS
        if "metallic" not in channels:
            orm[..., 2] = METALLIC
    m.orm = encode(quantize8(orm))
    return m


def quantize8(pixels: np.ndarray) -> np.ndarray:
    """[0, 1] floats (clamped) as uint8, rounded to nearest."""
    return np.round(np.clip(pixels, 0.0, 1.0) * 255).astype(np.uint8)
