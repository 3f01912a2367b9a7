"""Every kernel module compiles for CUDA (PTX for sm_75 and sm_90), even on a machine with
no GPU: the code generator and NVRTC accept the CUDA path that CI cannot run."""

import pathlib
import re

import pytest
import warp as wp

from warp_kernels import (
    _runtime,
    bake,
    coherence,
    film,
    fractal,
    gabor,
    mapping,
    mesh,
    perlin,
    raycast,
    shading,
    wavelet,
)
from warp_kernels._runtime import staging

# the Gabor noise's modules with their table built
gabor.warp_modules()
MODULES = [
    gabor.kernels,
    staging,
    coherence,
    raycast,
    bake,
    perlin,
    wavelet,
    fractal,
    mapping,
    film,
    shading,
    mesh,
]
ENTRIES = {
    gabor.kernels: [
        f"gabor_{mode}{kind}_kernel"
        for mode in ("solid", "surface", "planar")
        for kind in ("", "_complex", "_gradient")
    ]
    + ["gabor_phasor_kernel"],
    fractal: ["fractal_phasor_kernel", "fractal_accumulate_3d_kernel"],
    mapping: ["mapping_surface_gradient_kernel", "mapping_gradient3_kernel"],
    raycast: ["ray_gather_hits"],
    mesh: ["mesh_corner_groups", "mesh_group_sums", "mesh_vertex_normals"],
}
NO_LOCAL = [gabor.kernels, fractal, mapping]


def module_name(module) -> str:
    return module if isinstance(module, str) else module.__name__


def ptx_of(ptx: dict, module) -> str:
    """The PTX file of `module` (its name ends in the module's name, then a hash)."""
    pattern = re.compile(rf"wp_{re.escape(module_name(module))}_[0-9a-f]+\.sm")
    (text,) = [t for name, t in ptx.items() if pattern.match(name)]
    return text


@pytest.mark.parametrize("arch", [75, 90])
def test_kernel_modules_compile_to_ptx(arch, tmp_path):
    _runtime.init()
    for module in MODULES:
        wp.compile_aot_module(module, arch=arch, use_ptx=True, module_dir=str(tmp_path))
    ptx = {p.name: p.read_text() for p in pathlib.Path(tmp_path).rglob(f"*.sm{arch}.ptx")}
    assert len(ptx) == len(MODULES)
    for module, entries in ENTRIES.items():
        text = ptx_of(ptx, module)
        for entry in entries:
            assert f".entry {entry}" in text, (module_name(module), entry)
    # the noise kernels and their output variants keep every value in registers: no
    # per-thread stack (.local) for the cell loop's state, whatever the output kind
    for module in NO_LOCAL:
        assert ".local" not in ptx_of(ptx, module), module.__name__


def test_the_smooth_normals_compile_without_fused_multiply_adds(tmp_path):
    """The mesh module is built with fuse_fp off: no fma in its float64 arithmetic, so
    that CUDA rounds every step as numpy does (`tests/test_mesh_normals.py`)."""
    _runtime.init()
    wp.compile_aot_module(mesh, arch=90, use_ptx=True, module_dir=str(tmp_path))
    (path,) = [p for p in pathlib.Path(tmp_path).rglob("*.sm90.ptx") if "mesh" in p.name]
    text = path.read_text()
    assert ".entry mesh_group_sums" in text and "mul.rn.f64" in text
    assert "fma.rn.f64" not in text
    # IEEE division and square root, round-to-nearest conversion to float32: numpy's
    assert "div.rn.f64" in text and "sqrt.rn.f64" in text and "cvt.rn.f32.f64" in text
