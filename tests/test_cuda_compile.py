"""Every kernel module compiles for CUDA (PTX for sm_75 and sm_90), even on a machine with
no GPU: the code generator and NVRTC accept the CUDA path that CI cannot run."""

import pathlib

import pytest
import warp as wp

from warp_kernels import (
    _runtime,
    bake,
    film,
    fractal,
    gabor,
    mapping,
    perlin,
    raycast,
    shading,
    wavelet,
)

MODULES = [gabor, raycast, bake, perlin, wavelet, fractal, mapping, film, shading]
ENTRIES = {
    gabor: [
        f"gabor_{mode}{kind}_kernel"
        for mode in ("solid", "surface", "planar")
        for kind in ("", "_complex", "_gradient")
    ]
    + ["gabor_phasor_kernel"],
    fractal: ["fractal_phasor_kernel", "fractal_accumulate_3d_kernel"],
    mapping: ["mapping_surface_gradient_kernel", "mapping_gradient3_kernel"],
    raycast: ["ray_gather_hits", "ray_scatter_values"],
}
NO_LOCAL = [gabor, fractal, mapping]


@pytest.mark.parametrize("arch", [75, 90])
def test_kernel_modules_compile_to_ptx(arch, tmp_path):
    _runtime.init()
    for module in MODULES:
        wp.compile_aot_module(module, arch=arch, use_ptx=True, module_dir=str(tmp_path))
    ptx = {p.name: p.read_text() for p in pathlib.Path(tmp_path).rglob(f"*.sm{arch}.ptx")}
    assert len(ptx) == len(MODULES)
    for module, entries in ENTRIES.items():
        text = next(t for name, t in ptx.items() if module.__name__ in name)
        for entry in entries:
            assert f".entry {entry}" in text, (module.__name__, entry)
    # the noise kernels and their output variants keep every value in registers: no
    # per-thread stack (.local) for the cell loop's state, whatever the output kind
    for module in NO_LOCAL:
        text = next(t for name, t in ptx.items() if module.__name__ in name)
        assert ".local" not in text, module.__name__
