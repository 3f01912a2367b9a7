"""GaborNoise.evaluate's host paths: float32 input taken as it is, the chunked two-lane path
(what CUDA runs, here on the CPU) equal to one resident launch, and float32's range."""

import numpy as np
import pytest

from warp_kernels import GaborNoise
from warp_kernels.args import check_inputs


def inputs(mode, n, seed=0):
    rng = np.random.default_rng(seed)
    dim = 2 if mode == "planar" else 3
    points = rng.uniform(-8.0, 8.0, (n, dim))
    normals = rng.normal(size=(n, 3))
    footprint = rng.normal(size=(n, dim, 2)) * 0.05
    return points, normals, footprint


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
def test_float32_input_and_chunked_lanes_give_the_same_values(mode):
    noise = GaborNoise(frequency=3.0, seed=11)
    points, normals, footprint = inputs(mode, 5003)
    for fp in (None, footprint):
        want = noise.evaluate(points, normals=normals, footprint=fp, mode=mode, device="cpu")
        assert want.dtype == np.float32 and np.abs(want).max() > 0.5
        f32 = None if fp is None else fp.astype(np.float32)
        got = noise.evaluate(
            points.astype(np.float32), normals.astype(np.float32), f32, mode=mode, device="cpu"
        )
        np.testing.assert_array_equal(got, want)
        pts, nrm, _, fp32 = check_inputs(points, normals, fp, mode, np.float32)
        host = [pts, nrm if mode == "surface" else None, fp32]
        for chunk in (701, 5003, 1 << 20):  # many chunks in two lanes, one, one partial
            got = noise._evaluate_streamed(host, mode, "cpu", chunk=chunk)
            np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("mode", ["planar", "surface"])
def test_strided_input_in_the_chunked_lanes(mode):
    """The fields of one structured array (strided views, as the service's structured .npy
    body gives them) through the two lanes: the values of contiguous arrays."""
    noise = GaborNoise(frequency=3.0, seed=5)
    points, normals, footprint = inputs(mode, 3001, seed=2)
    dim = points.shape[1]
    rec = np.zeros(
        len(points),
        [("footprint", "<f4", (dim, 2)), ("points", "<f4", (dim,)), ("normals", "<f4", (3,))],
    )
    rec["points"], rec["normals"], rec["footprint"] = points, normals, footprint
    want = noise.evaluate(
        np.ascontiguousarray(rec["points"]),
        np.ascontiguousarray(rec["normals"]),
        np.ascontiguousarray(rec["footprint"]),
        mode=mode,
        device="cpu",
    )
    assert not rec["points"].flags.c_contiguous
    got = _streamed(noise, rec["points"], rec["normals"], rec["footprint"], mode)
    np.testing.assert_array_equal(got, want)
    got = noise.evaluate(rec["points"], rec["normals"], rec["footprint"], mode=mode, device="cpu")
    np.testing.assert_array_equal(got, want)


def test_points_past_float32_range_are_rejected():
    with pytest.raises(ValueError, match="^points: contains NaN or infinite values"):
        GaborNoise().evaluate(np.array([[1.0e39, 0.0, 0.0]]), device="cpu")


def test_input_arrays_are_not_modified():
    noise = GaborNoise(period=2.0)
    points, normals, footprint = inputs("surface", 100)
    before = [a.copy() for a in (points, normals, footprint)]
    noise.evaluate(points, normals, footprint, mode="surface", device="cpu")
    for a, b in zip((points, normals, footprint), before, strict=True):
        np.testing.assert_array_equal(a, b)


def _streamed(noise, points, normals, footprint, mode, chunk=701):
    """The CUDA path's host side (shape checks only, values tested by the staging kernel)."""
    pts, nrm, _, fp = check_inputs(points, normals, footprint, mode, np.float32, values=False)
    host = [pts, nrm if mode == "surface" else None, fp]  # any strides, as evaluate passes them
    return noise._evaluate_streamed(host, mode, "cpu", chunk=chunk)


@pytest.mark.parametrize(
    "mode, field, row, bad",
    [
        ("solid", "points", 1500, np.nan),
        ("planar", "points", 4000, np.inf),
        ("surface", "points", 3, -np.inf),
        ("surface", "normals", 2100, np.nan),
        ("surface", "normals", 4999, 0.0),  # the whole row: a zero-length normal
        ("surface", "footprint", 700, np.inf),
        ("planar", "footprint", 0, np.nan),
        ("solid", "points", 10, 1.0e39),  # past float32's range
    ],
)
def test_device_value_tests_say_what_the_host_says(mode, field, row, bad):
    noise = GaborNoise(frequency=3.0, seed=2)
    arrays = dict(zip(("points", "normals", "footprint"), inputs(mode, 5003), strict=True))
    _spoil(arrays, field, row, bad)
    args = (arrays["points"], arrays["normals"], arrays["footprint"])
    assert _same_error(noise, args, mode).startswith(f"{field}: contains ")


def _spoil(arrays, field: str, row: int, bad: float) -> None:
    """One bad value in `arrays[field]` at `row` (0.0: the whole row, a zero normal)."""
    if bad == 0.0:
        arrays[field][row] = 0.0
    else:
        arrays[field][(row, 0) if field != "footprint" else (row, 1, 1)] = bad


def _same_error(noise, args, mode: str, chunk: int = 701) -> str:
    """The message of the host's value test, once the device's (`_streamed`) is the same."""
    with pytest.raises(ValueError) as host_error:
        noise.evaluate(*args, mode=mode, device="cpu")
    with pytest.raises(ValueError) as device_error:
        _streamed(noise, *args, mode=mode, chunk=chunk)
    assert str(device_error.value) == str(host_error.value)
    return str(host_error.value)


def test_device_value_tests_report_the_first_failing_check():
    """Bad points and bad normals in different chunks and lanes: the points' message, as on
    the host, where points are tested first."""
    noise = GaborNoise(frequency=3.0)
    points, normals, footprint = inputs("surface", 3000)
    normals[5] = 0.0
    points[2900, 2] = np.nan
    with pytest.raises(ValueError, match="^points: contains NaN or infinite values$"):
        _streamed(noise, points, normals, footprint, "surface")


def test_staging_lanes_are_reused_and_threads_share_the_pool():
    from concurrent.futures import ThreadPoolExecutor

    from warp_kernels._runtime import staging

    noise = GaborNoise(frequency=3.0, seed=5)
    cases = [inputs("surface", 2000 + 300 * k, seed=k) for k in range(4)]
    want = [noise.evaluate(*c, mode="surface", device="cpu") for c in cases]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda c: _streamed(noise, *c, "surface", chunk=1 << 20), cases * 3))
    for k, g in enumerate(got):
        np.testing.assert_array_equal(g, want[k % 4])
    lane = staging.STAGING.acquire("cpu", ("surface", True, True), 4096)
    staging.STAGING.release(lane)
    assert staging.STAGING.acquire("cpu", ("surface", True, True), 4096) is lane
    staging.STAGING.release(lane)


def test_large_copies_split_across_threads_copy_every_row(monkeypatch):
    from warp_kernels import _runtime

    monkeypatch.setattr(_runtime, "cpu_threads", lambda: 3)
    rng = np.random.default_rng(2)
    src = rng.normal(size=(2_000_003, 3)).astype(np.float32)  # 24 MB: three parts
    dst = np.zeros_like(src)
    _runtime.copy_rows(dst, src)
    np.testing.assert_array_equal(dst, src)
    small = np.zeros((5, 3), dtype=np.float32)
    _runtime.copy_rows(small, src[:5])
    np.testing.assert_array_equal(small, src[:5])


def test_staging_lanes_of_every_output_kind_are_kept_between_calls():
    """Two lanes per output kind (value, complex, gradient) survive calls for the other
    kinds: a lane that had to be made again would pin new host memory on CUDA."""
    from warp_kernels._runtime import staging

    pool = staging.StagingPool()
    shapes = [("surface", True, True, kind) for kind in range(3)]
    first = [[pool.acquire("cpu", shape, 4096) for _ in range(2)] for shape in shapes]
    for lanes in first:
        for lane in lanes:
            pool.release(lane)
    again = [[pool.acquire("cpu", shape, 4096) for _ in range(2)] for shape in shapes]
    for made, kept in zip(first, again, strict=True):
        assert {id(lane) for lane in made} == {id(lane) for lane in kept}


def _records(points, normals, footprint, dtype=None):
    """points, normals, footprint as the float32 fields of one structured array."""
    dim = points.shape[1]
    dtype = dtype or [
        ("footprint", "<f4", (dim, 2)),
        ("points", "<f4", (dim,)),
        ("normals", "<f4", (3,)),
    ]
    rec = np.zeros(len(points), dtype)
    rec["points"], rec["normals"], rec["footprint"] = points, normals, footprint
    return rec


def test_record_rows_finds_the_fields_of_one_array_of_records():
    from warp_kernels._runtime import record_rows

    points, normals, footprint = inputs("surface", 50, seed=3)
    rec = _records(points, normals, footprint)
    flat, stride, offsets = record_rows([rec["points"], None, rec["footprint"]])
    assert stride == rec.dtype.itemsize == 48 and offsets == [24, None, 0]
    assert len(flat) == 49 * 48 + 36  # from the footprint's first value to the last point
    raw = rec.view(np.uint8)
    np.testing.assert_array_equal(flat, raw[: len(flat)])
    row = flat[7 * 48 : 8 * 48].view(np.float32)
    np.testing.assert_array_equal(row[6:9], rec["points"][7])  # a field read at its offset
    # separate arrays, another dtype, a row mostly gaps, unpacked rows: no records
    f32 = [a.astype(np.float32) for a in (points, normals)]
    assert record_rows(f32) is None
    assert record_rows([rec["points"].astype(np.float64)]) is None
    wide = np.zeros((50, 100), np.float32)
    assert record_rows([wide[:, :3]]) is None  # 400-byte rows for 12 bytes of points
    assert record_rows([wide[:, ::2][:, :3]]) is None  # values not packed in a row
    assert record_rows([np.zeros((0, 3), np.float32)]) is None


@pytest.mark.parametrize("mode", ["planar", "solid", "surface"])
@pytest.mark.parametrize("padded", [False, True])
def test_records_copied_whole_give_the_values_of_separate_arrays(mode, padded, monkeypatch):
    """Records through the lanes in one copy per chunk (with gaps between the fields, and
    a chunk that ends inside the buffer): the values of contiguous arrays, the records
    path taken and the input not written."""
    from warp_kernels._runtime import staging

    noise = GaborNoise(frequency=3.0, seed=9)
    points, normals, footprint = inputs(mode, 3001, seed=4)
    dim = points.shape[1]
    dtype = None
    if padded:
        dtype = np.dtype(
            [
                ("flag", "u1"),
                ("points", "<f4", (dim,)),
                ("normals", "<f4", (3,)),
                ("footprint", "<f4", (dim, 2)),
            ],
            align=True,
        )
    rec = _records(points, normals, footprint, dtype)
    before = rec.copy()
    want = noise.evaluate(
        *(np.ascontiguousarray(rec[k]) for k in ("points", "normals", "footprint")),
        mode=mode,
        device="cpu",
    )
    calls = []
    upload = staging.StagingLane.upload_records

    def counted(self, rows, m, stride, offsets):
        calls.append((len(rows), m, stride))
        return upload(self, rows, m, stride, offsets)

    monkeypatch.setattr(staging.StagingLane, "upload_records", counted)
    got = _streamed(noise, rec["points"], rec["normals"], rec["footprint"], mode, chunk=1000)
    np.testing.assert_array_equal(got, want)
    assert [m for _, m, _ in calls] == [1000, 1000, 1000, 1]
    assert all(stride == rec.dtype.itemsize for _, _, stride in calls)
    np.testing.assert_array_equal(rec, before)


@pytest.mark.parametrize(
    "mode, field, row, bad",
    [
        ("solid", "points", 2500, np.nan),
        ("surface", "normals", 10, 0.0),
        ("planar", "footprint", 1999, np.inf),
    ],
)
def test_records_copied_whole_are_tested_as_the_host_tests_them(mode, field, row, bad):
    noise = GaborNoise(frequency=3.0, seed=2)
    rec = _records(*inputs(mode, 3001, seed=6))
    _spoil(rec, field, row, bad)
    _same_error(noise, (rec["points"], rec["normals"], rec["footprint"]), mode, chunk=1000)
