"""Spatial ordering of incoherent points (warp_kernels.coherence): a speed measure only, so
what it must show is that it changes no value, that its order is the Morton order of the
cells, and that `coherent_points` is seen by its own thread only."""

import threading

import numpy as np
import pytest
import warp as wp

from warp_kernels import Fractal, GaborNoise, coherence
from warp_kernels.noise import EvalContext

DEVICES = [
    "cpu",
    pytest.param(
        "cuda:0", marks=pytest.mark.skipif(not wp.is_cuda_available(), reason="no CUDA device")
    ),
]


def launch_inputs(mode, n, device, seed=3):
    rng = np.random.default_rng(seed)
    dim = 2 if mode == "planar" else 3
    vec = wp.vec2 if dim == 2 else wp.vec3
    pts = rng.uniform(-6.0, 6.0, (n, dim)).astype(np.float32)
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    fu = (rng.normal(size=(n, dim)) * 0.05).astype(np.float32)
    fv = (rng.normal(size=(n, dim)) * 0.05).astype(np.float32)
    return dict(
        points=wp.array(pts, dtype=vec, device=device),
        normals=wp.array(nrm, dtype=wp.vec3, device=device) if mode == "surface" else None,
        footprint_u=wp.array(fu, dtype=vec, device=device),
        footprint_v=wp.array(fv, dtype=vec, device=device),
    )


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("output", ["value", "phase", "gradient"])
@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_sorted_launch_gives_the_same_values_in_the_callers_order(
    device, mode, output, monkeypatch
):
    noise = GaborNoise(frequency=2.0, seed=5)
    kw = launch_inputs(mode, 3001, device)
    kw["output"] = output
    with coherence.coherent_points():  # in input order
        want = noise.launch(EvalContext(**kw, mode=mode, device=device)).numpy()
    assert np.abs(want).max() > 0.3
    taken = []
    real = coherence.spatial_order

    def spy(*args, **kwargs):
        order = real(*args, **kwargs)
        taken.append(order.numpy())
        return order

    force_order(monkeypatch)
    monkeypatch.setattr(coherence, "spatial_order", spy)
    got = noise.launch(EvalContext(**kw, mode=mode, device=device)).numpy()
    assert len(taken) == 1 and not np.array_equal(taken[0], np.arange(3001))  # it did sort
    np.testing.assert_array_equal(got, want)


def force_order(monkeypatch):
    """Launches of any size and device sort, as large CUDA launches do (still not inside
    `coherent_points`, nor on a caller's stream)."""
    real = coherence.wants_order
    big = coherence.ORDER_MIN_POINTS
    monkeypatch.setattr(
        coherence, "wants_order", lambda n, dev, stream: real(big, "cuda:0", stream)
    )


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("output", ["value", "phase", "gradient"])
def test_an_octave_sum_sorts_once_for_all_its_octaves(device, output, monkeypatch):
    noise = Fractal(GaborNoise(frequency=2.0, seed=5), octaves=3)
    kw = launch_inputs("solid", 3001, device)
    kw["output"] = output
    with coherence.coherent_points():
        want = noise.launch(EvalContext(**kw, mode="solid", device=device)).numpy()
    calls = []
    real = coherence.spatial_order

    def spy(points, inv_cell, dev):
        calls.append(tuple(inv_cell))
        return real(points, inv_cell, dev)

    force_order(monkeypatch)
    monkeypatch.setattr(coherence, "spatial_order", spy)
    got = noise.launch(EvalContext(**kw, mode="solid", device=device)).numpy()
    finest = max(tuple(layer.params(3).inv_cell) for layer in noise.layers)
    assert calls == [finest]  # one sort, by the finest octave's cells
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("device", DEVICES)
def test_spatial_order_is_a_permutation_in_morton_order_of_cells(device):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-4.0, 4.0, (2000, 3)).astype(np.float32)
    inv_cell = (1.5, 1.5, 1.5)
    order = coherence.spatial_order(wp.array(pts, dtype=wp.vec3, device=device), inv_cell, device)
    order = order.numpy()
    assert sorted(order.tolist()) == list(range(len(pts)))
    cells = (np.floor(pts * 1.5).astype(np.int64) & 1023).astype(np.uint64)
    key = np.zeros(len(pts), dtype=np.uint64)
    for bit in range(10):
        for axis in range(3):
            key |= ((cells[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    assert np.all(np.diff(key[order].astype(np.int64)) >= 0)
    assert len(np.unique(key)) < len(pts)  # cells shared by several points: ties kept


def test_coherent_points_is_seen_by_its_own_thread_only():
    big = coherence.ORDER_MIN_POINTS
    seen = {}
    inside, done = threading.Event(), threading.Event()

    def other():
        inside.wait(5)
        seen["other"] = coherence.wants_order(big, "cuda:0", None)
        done.set()

    t = threading.Thread(target=other)
    t.start()
    with coherence.coherent_points():
        seen["inside"] = coherence.wants_order(big, "cuda:0", None)
        inside.set()
        done.wait(5)
    t.join()
    seen["after"] = coherence.wants_order(big, "cuda:0", None)
    assert seen == {"inside": False, "other": True, "after": True}
    assert not coherence.wants_order(big, "cpu", None)  # a CPU thread does not diverge
    assert not coherence.wants_order(big - 1, "cuda:0", None)
    assert not coherence.wants_order(big, "cuda:0", object())  # a caller's stream
