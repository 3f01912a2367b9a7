"""POST /v1/noise/points with one raw .npy body (application/x-npy): the same values as
multipart and the core, parameters from the query, and its own error classes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from svc_helpers import assert_problem, from_npy, npy, rng_points

from warp_kernels import GaborNoise

NOISE = {"frequency": 3.0, "impulses": 8.0, "seed": 7}
NPY = "application/x-npy"


def post_raw(client, body: bytes, params=None, accept=NPY):
    query = {} if params is None else {"params": json.dumps(params)}
    return client.post(
        "/v1/noise/points",
        content=body,
        params=query,
        headers={"content-type": NPY, "accept": accept},
    )


@pytest.mark.parametrize("dtype", ["<f4", ">f8", "<i4"])
def test_raw_npy_equals_multipart_and_core(client, device, dtype):
    p = (rng_points(3001) * (50 if dtype == "<i4" else 1)).astype(dtype)
    params = {"noise": NOISE, "mode": "solid"}
    r = post_raw(client, npy(p), params)
    assert r.status_code == 200, r.text
    values = from_npy(r.content)
    want = GaborNoise(**NOISE).evaluate(p.astype(np.float64), mode="solid", device=device)
    np.testing.assert_array_equal(values, want)
    assert values.std() > 0.1
    multi = client.post(
        "/v1/noise/points",
        data={"params": json.dumps(params)},
        files={"points": ("p.npy", npy(p), NPY)},
        headers={"accept": NPY},
    )
    np.testing.assert_array_equal(from_npy(multi.content), values)


def test_raw_npy_planar_fortran_order_and_default_params(client, device):
    p = np.asfortranarray(rng_points(500, 2, seed=4))
    r = post_raw(client, npy(p), {"noise": NOISE, "mode": "planar"}, accept="application/json")
    assert r.status_code == 200, r.text
    want = GaborNoise(**NOISE).evaluate(np.ascontiguousarray(p), mode="planar", device=device)
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
    r = post_raw(client, npy(rng_points(50)))  # no params: the defaults
    want = GaborNoise().evaluate(rng_points(50), mode="solid", device=device)
    np.testing.assert_array_equal(from_npy(r.content), want)


def test_raw_npy_errors_name_their_field(client):
    good = npy(rng_points(10))
    assert_problem(post_raw(client, b"not an npy file at all"), 422, "points")
    assert_problem(post_raw(client, b""), 422, "points")
    assert_problem(post_raw(client, good[:-4]), 422, "points")  # data shorter than its header
    assert_problem(post_raw(client, good + b"\0" * 8), 422, "points")
    assert_problem(post_raw(client, npy(np.array(["a", "b"]))), 422, "points")
    assert_problem(post_raw(client, npy(rng_points(10, 4))), 422, "points")
    bad = rng_points(10)
    bad[3, 1] = np.nan
    assert_problem(post_raw(client, npy(bad)), 422, "points")
    r = post_raw(client, good, {"noise": NOISE, "mode": "surface"})
    assert_problem(r, 422, "normals")  # surface mode needs normals: a structured body
    r = client.post(
        "/v1/noise/points",
        content=good,
        params={"params": "{not json"},
        headers={"content-type": NPY},
    )
    assert_problem(r, 422, "params")
    assert_problem(post_raw(client, good, {"noise": {"frequency": -1}}), 422, "noise.frequency")
    # numpy's header reader takes negative lengths: a 422, not the reshape's error
    head = "{'descr': '<f4', 'fortran_order': False, 'shape': (-1, -3), }".ljust(117) + "\n"
    negative = b"\x93NUMPY\x01\x00" + len(head).to_bytes(2, "little") + head.encode() + bytes(12)
    assert_problem(post_raw(client, negative), 422, "points")


# -- one structured .npy of points, normals and footprints ------------------------------------


def records(**fields) -> np.ndarray:
    """A structured (N,) array with one field per keyword (name -> (N, ...) array)."""
    n = len(next(iter(fields.values())))
    dtype = np.dtype([(k, v.dtype, v.shape[1:]) for k, v in fields.items()])
    out = np.empty(n, dtype=dtype)
    for k, v in fields.items():
        out[k] = v
    return out


def footprints(n: int, dim: int = 3, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.05, 0.05, (n, dim, 2))


@pytest.mark.parametrize("mode", ["solid", "surface", "planar"])
def test_structured_npy_equals_the_core_and_multipart(client, device, mode):
    """points + footprint (+ normals in surface mode) as the fields of one array: the
    core's values for the same arrays, and multipart's answer, to the bit."""
    dim = 2 if mode == "planar" else 3
    p = rng_points(2001, dim, seed=2).astype(np.float32)
    j = footprints(2001, dim).astype(np.float32)
    fields = {"points": p, "footprint": j}
    if mode == "surface":
        fields["normals"] = rng_points(2001, 3, seed=3).astype(np.float32)
    params = {"noise": NOISE, "mode": mode}
    r = post_raw(client, npy(records(**fields)), params)
    assert r.status_code == 200, r.text
    values = from_npy(r.content)
    want = GaborNoise(**NOISE).evaluate(
        p, normals=fields.get("normals"), footprint=j, mode=mode, device=device
    )
    np.testing.assert_array_equal(values, want)
    unfiltered = GaborNoise(**NOISE).evaluate(p, normals=fields.get("normals"), mode=mode)
    assert np.abs(values - unfiltered).max() > 1e-3  # the footprint was used
    multi = client.post(
        "/v1/noise/points",
        data={"params": json.dumps(params)},
        files={k: (f"{k}.npy", npy(v), NPY) for k, v in fields.items()},
        headers={"accept": NPY},
    )
    np.testing.assert_array_equal(from_npy(multi.content), values)


def test_structured_npy_field_order_dtypes_and_padding(client, device):
    """Fields in any order, of any numeric dtype, with padding between them (an aligned
    dtype) or big-endian: the same values as the plain arrays."""
    p = rng_points(700, seed=5)
    j = footprints(700)
    n = rng_points(700, seed=6)
    dtype = np.dtype(
        [
            ("footprint", ">f8", (3, 2)),
            ("flag", "u1"),
            ("normals", "<f4", (3,)),
            ("points", "<f8", (3,)),
        ],
        align=True,
    )
    dtype = np.dtype({k: dtype.fields[k] for k in ("footprint", "normals", "points")})
    body = np.zeros(700, dtype=dtype)
    body["footprint"], body["normals"], body["points"] = j, n, p
    assert body.dtype.itemsize > 48 + 12 + 24  # gaps between the fields
    r = post_raw(client, npy(body), {"noise": NOISE, "mode": "surface"})
    assert r.status_code == 200, r.text
    want = GaborNoise(**NOISE).evaluate(
        p, normals=body["normals"], footprint=j, mode="surface", device=device
    )
    np.testing.assert_array_equal(from_npy(r.content), want)


def test_structured_npy_errors_name_the_field(client):
    p = rng_points(10).astype(np.float32)
    j = footprints(10).astype(np.float32)

    def post(arr, mode="solid"):
        return post_raw(client, npy(arr), {"noise": NOISE, "mode": mode})

    assert_problem(post(records(footprint=j)), 422, "points")  # no points field
    assert_problem(post(records(points=p, colour=p)), 422, "colour")  # not a field of ours
    assert_problem(post(records(points=p, footprint=j[:, :, :1])), 422, "footprint")
    assert_problem(post(records(points=np.hstack([p, p[:, :1]]))), 422, "points")  # (4,)
    assert_problem(post(records(points=p, normals=p[:, 0]), "surface"), 422, "normals")
    assert_problem(post(records(points=p, footprint=j), "surface"), 422, "normals")
    assert_problem(post(records(points=p, footprint=j), "planar"), 422, "points")
    text = np.array(["abc"] * 10)
    assert_problem(post(records(points=p, normals=text)), 422, "normals")  # not numeric
    nested = np.zeros(10, dtype=[("points", [("x", "f4"), ("y", "f4"), ("z", "f4")])])
    assert_problem(post(nested), 422, "points")
    assert_problem(post(records(points=p, footprint=j).reshape(2, 5)), 422, "points")  # 2-D
    bad = j.copy()
    bad[4, 1, 0] = np.inf
    assert_problem(post(records(points=p, footprint=bad)), 422, "footprint")
    far = p.astype(np.float64)
    far[2, 0] = 1e300
    assert_problem(post(records(points=far, footprint=j)), 422, "points")


def test_structured_npy_fields_are_views_of_the_body():
    """The fields of the body's array are numpy views of the body's buffer: no copies."""
    from service.bodies.points import npy_view, point_fields

    arr = records(points=rng_points(50), footprint=footprints(50))
    buf = bytearray(npy(arr))
    points, normals, footprint = point_fields(npy_view(buf, "points", structured=True))
    assert normals is None
    for field in (points, footprint):
        assert np.shares_memory(field, np.frombuffer(buf, np.uint8))
    np.testing.assert_array_equal(points, arr["points"])
    np.testing.assert_array_equal(footprint, arr["footprint"])
    with pytest.raises(Exception, match="numeric"):  # multipart parts stay plain arrays
        npy_view(buf, "points")


def test_one_pass_over_the_records_stands_for_the_fields_checks():
    """records_within: one float dtype throughout, every value finite and in bounds, else
    False (and the fields are checked one by one, naming the bad one)."""
    from service.bodies.arrays import records_within
    from service.bodies.points import npy_view, point_fields

    def fields(arr, numpy_buffer=False):
        raw = npy(arr)
        buf = np.frombuffer(raw, np.uint8).copy() if numpy_buffer else bytearray(raw)
        return point_fields(npy_view(buf, "points", structured=True))

    good = records(points=rng_points(40), footprint=footprints(40))
    assert records_within(fields(good)[0], 10.0)
    assert records_within(fields(good, numpy_buffer=True)[0], 10.0)  # read_body(array=True)
    assert records_within(fields(good, numpy_buffer=True)[2], 10.0)
    assert not records_within(fields(good)[0], 0.5)  # out of this bound
    bad = good.copy()
    bad["footprint"][7, 2, 1] = np.nan
    assert not records_within(fields(bad)[0], 10.0)
    mixed = records(points=rng_points(40), footprint=footprints(40).astype(np.float32))
    assert not records_within(fields(mixed)[0], 10.0)  # two dtypes: field by field
    assert not records_within(rng_points(40), 10.0)  # a plain array


@pytest.mark.parametrize("where", [0, 1_000_003, -1])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e30])
def test_the_min_and_max_split_across_threads_see_every_value(where, bad):
    """A large array's min and max are taken in parts on threads: a NaN, an infinity or an
    outlier in any part (the first, a middle one, the last) reaches them as numpy's own."""
    from service.bodies import arrays

    values = np.random.default_rng(2).uniform(-3, 3, 3 * arrays.SPLIT_BYTES // 4 + 7)
    values = values.astype(np.float32)
    values[where] = bad
    want = (float(values.min()), float(values.max()))
    got = arrays.min_max(values)
    np.testing.assert_array_equal(got, want)
    strided = values[where % 2 :: 2]  # not contiguous: one thread, the same answer
    np.testing.assert_array_equal(
        arrays.min_max(strided), (float(strided.min()), float(strided.max()))
    )


# -- multipart, parsed in memory (service/npy_body.py) ------------------------------------


def multipart_body(parts: list[tuple[str, str | None, bytes]], boundary="b0undary"):
    """A multipart/form-data body of (name, filename or None, data) parts."""
    out = b""
    for name, filename, data in parts:
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out += f"--{boundary}\r\nContent-Disposition: {disposition}\r\n\r\n".encode()
        out += data + b"\r\n"
    return out + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def test_split_multipart_views_the_body_and_joins_split_parts():
    from service.bodies.multipart import split_multipart

    p = npy(rng_points(1000))
    # data holding the boundary's first bytes: the parser hands out pieces of its own
    tricky = b"x\r\n--b0undar" * 300 + b"end"
    raw, ctype = multipart_body(
        [("params", None, b"{}"), ("points", "p.npy", p), ("t", "t", tricky)]
    )
    parts = split_multipart(bytearray(raw), ctype, 7)
    assert parts["params"] == (None, memoryview(b"{}")) or bytes(parts["params"][1]) == b"{}"
    assert parts["points"][0] == b"p.npy" and bytes(parts["points"][1]) == p
    assert isinstance(parts["points"][1], memoryview)  # a view of the body, not a copy
    assert bytes(parts["t"][1]) == tricky


def test_multipart_limits_and_malformed_bodies(client, device):
    p = npy(rng_points(10))

    def post(raw, ctype):
        return client.post("/v1/noise/points", content=raw, headers={"content-type": ctype})

    raw, ctype = multipart_body([("x", "x", b"1")] * 8 + [("points", "p.npy", p)])
    assert_problem(post(raw, ctype), 413, "body")
    raw, ctype = multipart_body([("points", None, p)])  # a text field, not a file part
    assert_problem(post(raw, ctype), 422, "points")
    raw, ctype = multipart_body([("params", None, b" " * (3 << 20) + b"{}"), ("points", "p", p)])
    assert_problem(post(raw, ctype), 413, "params")
    truncated = b"--b0undary\r\ngarbage"  # no part completes: no points
    assert_problem(post(truncated, "multipart/form-data; boundary=b0undary"), 422, "points")
    assert_problem(post(b"", "multipart/form-data"), 400, "body")
    raw, ctype = multipart_body([("points", "p.npy", p), ("points", "q.npy", b"junk")])
    r = post(raw, ctype)  # the first part of a name counts
    assert r.status_code == 200, r.text
    want = GaborNoise().evaluate(from_npy(p), mode="solid", device=device)
    np.testing.assert_array_equal(np.float32(r.json()["values"]), want)
