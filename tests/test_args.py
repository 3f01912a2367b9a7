"""The shared argument checks: the "<field>: " message contract and seed folding."""

import math

import numpy as np
import pytest

from warp_kernels import args


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: args.check_float("gain", 0.0, 0.0, 1.0), "gain"),  # open lower end
        (lambda: args.check_float("gain", 1.0000001, 0.0, 1.0), "gain"),
        (lambda: args.check_float("frequency", math.nan), "frequency"),
        (lambda: args.check_float("frequency", "fast"), "frequency"),
        (lambda: args.as_float("f_min", None), "f_min"),
        (lambda: args.check_int("padding", True), "padding"),  # bool is not an integer
        (lambda: args.check_int("padding", 2.0), "padding"),
        (lambda: args.check_int("resolution", 0, 1, 8), "resolution"),
        (lambda: args.check_seed("7"), "seed"),
        (lambda: args.check_mode("volume"), "mode"),
        (lambda: args.check_choice("spectrum", ["isotropic"], ("isotropic",)), "spectrum"),
        (lambda: args.check_octaves(17, 2.0, 0.5), "octaves"),
        (lambda: args.check_octaves(4, 1.0, 0.5), "lacunarity"),
        (lambda: args.check_array("points", [[0.0, math.inf, 0.0]], (3,), None), "points"),
        (lambda: args.check_array("footprint", np.zeros((2, 3, 2)), (3, 2), 3), "footprint"),
        (lambda: args.check_inputs(np.zeros((2, 3)), np.zeros((2, 3)), None, "surface"), "normals"),
    ],
)
def test_every_check_names_its_field(call, field):
    with pytest.raises(ValueError) as info:
        call()
    assert str(info.value).startswith(f"{field}: ")


def test_checks_return_the_converted_value():
    assert args.check_float("gain", np.float32(1.0), 0.0, 1.0) == 1.0  # closed upper end
    assert type(args.check_int("resolution", np.int64(8), 1, 8)) is int
    assert args.check_octaves(np.int32(3), "2", 0.5) == (3, 2.0, 0.5)
    pts, nrm, lengths, fp = args.check_inputs(
        np.ones((4, 2), np.float32), None, np.zeros((4, 2, 2)), "planar"
    )
    assert pts.dtype == np.float64 and pts.shape == (4, 2)
    assert nrm is None and lengths is None and fp.shape == (4, 2, 2)
    _, nrm, lengths, _ = args.check_inputs(np.ones((2, 3)), [[0, 0, 2], [3, 4, 0]], None, "surface")
    np.testing.assert_allclose(lengths, [2.0, 5.0])


def test_fold_seed_is_a_32_bit_seed_that_keeps_small_ones():
    seeds = [0, 1, 2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**40 + 3, 2**63 + 11, -1, -(2**40)]
    for s in seeds:
        f = args.fold_seed(s)
        assert -(2**31) <= f < 2**31
        assert f % 2**32 == args.fold_seed_u32(s)
    assert [args.fold_seed(s) for s in (0, 5, 2**31 - 1)] == [0, 5, 2**31 - 1]
    # the high word is mixed in, not dropped
    assert args.fold_seed(2**40 + 3) != args.fold_seed(3)


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_prepare_inputs_in_float32_takes_float32_as_it_is_and_rounds_float64_once(mode):
    from warp_kernels.fractal import prepare_inputs

    rng = np.random.default_rng(8)
    dim = 2 if mode == "planar" else 3
    p64, n64 = rng.uniform(-9, 9, (500, dim)), rng.normal(size=(500, 3))
    f64 = rng.normal(size=(500, dim, 2))
    p32, f32 = p64.astype(np.float32), f64.astype(np.float32)
    want = prepare_inputs(p64, n64, f64, mode)  # float64 throughout
    for p, f in ((p64, f64), (p32, f32)):
        pts, nrm, fp = prepare_inputs(p, n64, f, mode, np.float32)
        assert pts.dtype == fp.dtype == np.float32
        np.testing.assert_array_equal(pts, want[0].astype(np.float32))
        np.testing.assert_array_equal(fp, want[2].astype(np.float32))
        if mode == "surface":
            assert nrm.dtype == np.float64
            np.testing.assert_array_equal(nrm, want[1])  # normalised in float64 still
    if mode == "solid":  # float32 input is not copied
        assert prepare_inputs(p32, None, f32, mode, np.float32)[0] is p32
