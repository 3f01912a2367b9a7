"""The work budget's probe (`service.cost.plan_chunks`): a fixed cost per call told apart
from the cost per point, on a clock the test drives (no timing in the test itself)."""

from __future__ import annotations

import numpy as np
import pytest

from service.problems import Problem
from service.work import cost


class Clock:
    now = 0.0

    def __call__(self) -> float:
        return self.now


class LineNoise:
    """A noise whose `evaluate` of m points takes fixed + m x per_point on `clock`."""

    filter = True

    def __init__(self, clock: Clock, fixed: float, per_point: float):
        self.clock, self.fixed, self.per_point = clock, fixed, per_point
        self.calls: list[int] = []

    def evaluate(
        self, points, normals=None, footprint=None, mode="solid", device=None, output="value"
    ):
        self.calls.append(len(points))
        self.clock.now += self.fixed + len(points) * self.per_point
        return np.zeros(len(points), np.float32)


@pytest.fixture
def clock(monkeypatch) -> Clock:
    c = Clock()
    monkeypatch.setattr(cost.time, "perf_counter", c)
    return c


def fetch(start, stop):
    return np.zeros((stop - start, 3)), None, None


def test_fit_recovers_the_line_through_two_probes():
    fixed, per_point = cost._fit((1e-3 + 256 * 2e-8, 256), (1e-3 + 2048 * 2e-8, 2048))
    assert fixed == pytest.approx(1e-3, rel=1e-9) and per_point == pytest.approx(2e-8, rel=1e-9)
    # probes in either order, the larger one smaller
    assert cost._fit((3.0, 100), (1.0, 10)) == pytest.approx((1.0 - 10 * 2 / 90, 2 / 90))
    # no separation: every second on the points of the larger probe (an upper bound)
    assert cost._fit((1e-3, 256), (0.9e-3, 2048)) == (0.0, 0.9e-3 / 2048)
    assert cost._fit((1e-3, 256), (2e-3, 256)) == (0.0, 2e-3 / 256)
    # a line through the origin or below it: no negative fixed cost
    assert cost._fit((1.0, 10), (10.0, 100)) == (0.0, pytest.approx(0.1))
    assert cost._fit((1.0, 10), (20.0, 100))[0] == 0.0


def test_a_fixed_cost_per_call_does_not_shrink_the_chunks(clock):
    """1 ms a call and 15 ns a point (a GPU's shape): the chunk is what 0.1 s of points
    is at 15 ns (capped), where the probe's seconds per point would have made it 20x
    smaller; 4 M points are estimated at 4 M x 15 ns plus 1 ms per chunk."""
    noise = LineNoise(clock, 1e-3, 15e-9)
    n = 4_000_000
    chunk = cost.plan_chunks(
        cost.Workload(noise, n, fetch, "solid", "cpu", "points", "points"),
        max_chunk=1 << 23,
        budget_s=10.0,
    )
    assert noise.calls == [1, 256, 2048, 2048]
    assert chunk == pytest.approx((cost.CHUNK_S - 1e-3) / 15e-9, abs=2)
    upper = (1e-3 + 2048 * 15e-9) / 2048  # what the probe's seconds per point say
    assert cost.CHUNK_S / upper < chunk / 20
    # the estimate: refused exactly where the line says it is over the budget
    seconds = n * 15e-9 + 1e-3 * -(-n // chunk)
    cost.plan_chunks(
        cost.Workload(noise, n, fetch, "solid", "cpu", "p", "p"),
        max_chunk=1 << 23,
        budget_s=seconds * 1.01,
    )
    with pytest.raises(Problem) as exc:
        cost.plan_chunks(
            cost.Workload(noise, n, fetch, "solid", "cpu", "p", "p"),
            max_chunk=1 << 23,
            budget_s=seconds * 0.99,
        )
    assert exc.value.status == 413 and exc.value.field == "p"


def test_costly_points_are_still_refused_by_their_cost_per_point(clock):
    """No fixed cost, 1 ms a point: 10 k points are 10 s, over a 5 s budget (413); the
    chunk is 100 points (0.1 s)."""
    noise = LineNoise(clock, 0.0, 1e-3)
    with pytest.raises(Problem) as exc:
        cost.plan_chunks(
            cost.Workload(noise, 10_000, fetch, "solid", "cpu", "points", "pts"),
            max_chunk=1 << 20,
            budget_s=5.0,
        )
    assert exc.value.status == 413
    assert "us each" in exc.value.detail
    chunk = cost.plan_chunks(
        cost.Workload(noise, 4_000, fetch, "solid", "cpu", "p", "p"),
        max_chunk=1 << 20,
        budget_s=5.0,
    )
    assert chunk == cost.MIN_CHUNK  # 100 points of 0.1 s, raised to the smallest chunk


def test_a_quick_probe_far_within_both_thresholds_skips_the_second(clock):
    """Renders and bakes take only the estimate (`estimate_seconds`): 1 ms a call and 15 ns
    a point, 262 k points. The first probe's bound (every second on its 256 points: 1 s)
    is within half of a 10 s budget and of a 10 s job threshold: no second probe, that
    bound the answer. Against a 1.5 s job threshold the bound is over half of it: the
    second probe runs and the line's estimate (5 ms, not a job) comes back."""
    noise = LineNoise(clock, 1e-3, 15e-9)
    n = 262_144
    first = (1e-3 + 256 * 15e-9) / 256
    got = cost.estimate_seconds(
        cost.Workload(noise, n, fetch, "solid", "cpu", "p", "p"), budget_s=10.0, decide_s=10.0
    )
    assert noise.calls == [1, 256] and got == pytest.approx(first * n, rel=1e-9)
    noise.calls.clear()
    got = cost.estimate_seconds(
        cost.Workload(noise, n, fetch, "solid", "cpu", "p", "p"), budget_s=10.0, decide_s=1.5
    )
    assert noise.calls == [1, 256, 2048, 2048]
    assert got == pytest.approx(n * 15e-9 + 1e-3, rel=1e-6)  # one chunk: the whole request
    assert got < 0.01 and 0.5 * 1.5 < first * n < 1.5


def test_the_skipped_probe_never_passes_what_the_budget_refuses(clock):
    """A slow first probe (over a chunk's time) is never the answer, and a bound over half
    the budget always gets the second probe: costly work is refused as by `plan_chunks`."""
    noise = LineNoise(clock, 0.0, 1e-3)  # 256 points: 0.256 s, not quick
    with pytest.raises(Problem) as exc:
        cost.estimate_seconds(
            cost.Workload(noise, 10_000, fetch, "solid", "cpu", "pts", "pts"), budget_s=5.0
        )
    assert exc.value.status == 413 and exc.value.field == "pts"
    noise = LineNoise(clock, 0.0, 1e-4)  # quick (25.6 ms), bound 0.1 s for 1000 points
    for budget_s, probes in ((0.25, 1), (0.15, 3)):
        noise.calls.clear()
        cost.estimate_seconds(
            cost.Workload(noise, 1000, fetch, "solid", "cpu", "p", "p"), budget_s=budget_s
        )
        assert len(noise.calls) == 1 + probes  # the untimed first point, then the probes
    with pytest.raises(Problem):
        cost.estimate_seconds(
            cost.Workload(noise, 1000, fetch, "solid", "cpu", "p", "p"), budget_s=0.099
        )


class OnceNoise(LineNoise):
    """A LineNoise whose first call also pays a one-time cost (a tile built on first use)."""

    def __init__(self, clock: Clock, fixed: float, per_point: float, once: float):
        super().__init__(clock, fixed, per_point)
        self.once = once

    def evaluate(self, points, *args, **kwargs):
        if not self.calls:
            self.clock.now += self.once
        return super().evaluate(points, *args, **kwargs)


def test_a_noises_first_use_is_not_counted_per_point(clock):
    """0.3 s on a noise's first call (a periodic wavelet tile of 128^3 cells built): the
    estimate and the chunk are those of its cost per point, as if it had been built
    before; timed in the first probe, 0.3 s / 256 points x 1 M would have been a 413."""
    n = 1_000_000
    for noise in (OnceNoise(clock, 0.0, 1e-7, 0.3), LineNoise(clock, 0.0, 1e-7)):
        chunk, estimate = cost._plan(
            cost.Workload(noise, n, fetch, "solid", "cpu", "points", "points"),
            max_chunk=1 << 23,
            budget_s=10.0,
        )
        assert estimate == pytest.approx(n * 1e-7, rel=1e-6)
        assert chunk == pytest.approx(cost.CHUNK_S / 1e-7, rel=1e-6)


def test_a_body_still_arriving_is_probed_in_its_rows_in_for_its_whole_count(clock):
    """`rows`: the probe reads only the first rows (those of a body's first part), yet the
    estimate is for all n, and a 413 names the whole count."""
    n, rows = 1_000_000, 5_000
    reads: list[tuple[int, int]] = []

    def first_rows(start, stop):
        reads.append((start, stop))
        return np.zeros((stop - start, 3)), None, None

    noise = LineNoise(clock, 0.0, 1e-7)
    work = cost.Workload(noise, n, first_rows, "solid", "cpu", "points", "points", rows=rows)
    _, estimate = cost._plan(work, max_chunk=1 << 23, budget_s=10.0)
    assert max(stop for _, stop in reads) <= rows and len(reads) >= 3
    assert max(stop for _, stop in reads) > rows // 2  # spread over the rows, not the first few
    assert estimate == pytest.approx(n * 1e-7, rel=1e-6)
    with pytest.raises(Problem) as exc:
        cost._plan(work, max_chunk=1 << 23, budget_s=0.01)
    assert exc.value.status == 413 and f"{n} points" in exc.value.detail
