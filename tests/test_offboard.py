"""Offboard setpoint queue: timestamps, first-order hold, type_mask, rejection, freshness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.base import Setpoint
from autopilot.offboard import (
    IGNORE_VX,
    IGNORE_VY,
    IGNORE_VZ,
    IGNORE_X,
    IGNORE_Y,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
    SetpointQueue,
    queue_advance,
)

POS_ONLY = IGNORE_VX | IGNORE_VY | IGNORE_VZ | IGNORE_YAW_RATE
VEL_ONLY = IGNORE_X | IGNORE_Y | 4 | IGNORE_YAW | IGNORE_YAW_RATE


def ev(q: SetpointQueue, t_us: int) -> Setpoint:
    sp = Setpoint()
    assert q.evaluate(t_us, sp)
    return sp


def test_now_and_past_stamps_are_active_at_once() -> None:
    q = SetpointQueue()
    assert q.submit_local_ned(5_000_000, 0, 1, POS_ONLY, (1, 2, -3), (0, 0, 0), 0.5, 0)
    assert ev(q, 5_000_000).p_ned.tolist() == [1, 2, -3]
    assert q.submit_local_ned(5_000_000, 1000, 1, POS_ONLY, (4, 0, 0), (0, 0, 0), 0, 0)  # past
    assert ev(q, 5_000_000).p_ned[0] == 4 and q.queued == 0


def test_future_stamp_queued_until_its_time_then_first_order_hold() -> None:
    q = SetpointQueue()
    assert q.submit_local_ned(0, 2, 1, 0, (1.0, 0.0, -1.0), (0.5, 0.0, -0.1), 1.0, 0.2)
    assert q.queued == 1 and q.advance(1999) is None
    sp = Setpoint()
    assert not q.evaluate(1999, sp)
    sp = ev(q, 2000)
    assert sp.p_ned.tolist() == [1.0, 0.0, -1.0]
    sp = ev(q, 4000)  # 2 ms later: p + v dt, yaw + rate dt, feedforward passed on
    np.testing.assert_allclose(sp.p_ned, [1.001, 0.0, -1.0002], atol=1e-15)
    assert sp.yaw == pytest.approx(1.0004) and sp.yaw_rate == 0.2
    assert sp.v_ned.tolist() == [0.5, 0.0, -0.1]


def test_newest_due_setpoint_wins_and_same_stamp_replaces() -> None:
    q = SetpointQueue()
    for k in (3, 1, 2):
        assert q.submit_local_ned(0, k, 1, POS_ONLY, (k, 0, 0), (0, 0, 0), 0, 0)
    assert q.submit_local_ned(0, 2, 1, POS_ONLY, (20, 0, 0), (0, 0, 0), 0, 0)
    assert q.queued == 3
    assert ev(q, 2000).p_ned[0] == 20  # 1 and 2 due: 2 (replaced) is active
    assert ev(q, 3000).p_ned[0] == 3


def test_ignored_position_continues_from_previous_velocity_integrates() -> None:
    q = SetpointQueue()
    q.set_base(np.array([1.0, 1.0, -2.0]), 0.3)
    assert q.submit_local_ned(1_000_000, 0, 1, VEL_ONLY, (math.nan,) * 3, (1.0, 0.0, 0.0),
                              math.nan, math.nan)  # NaN in ignored fields is fine
    sp = ev(q, 1_500_000)
    np.testing.assert_allclose(sp.p_ned, [1.5, 1.0, -2.0])
    assert sp.yaw == pytest.approx(0.3)


def test_rejections_change_nothing() -> None:
    q = SetpointQueue()
    assert q.submit_local_ned(0, 0, 1, POS_ONLY, (1, 2, 3), (0, 0, 0), 0, 0)
    before = ev(q, 0).p_ned.copy()
    bad = [
        (0, 0, 8, POS_ONLY, (5, 5, 5), (0, 0, 0), 0, 0),  # MAV_FRAME_BODY_NED
        (0, 0, 1, POS_ONLY, (math.nan, 5, 5), (0, 0, 0), 0, 0),
        (0, 0, 1, POS_ONLY, (5, math.inf, 5), (0, 0, 0), 0, 0),
        (0, 0, 1, 0, (5, 5, 5), (math.nan, 0, 0), 0, 0),  # velocity used and NaN
        (0, 0, 1, POS_ONLY | 512, (5, 5, 5), (0, 0, 0), 0, 0),  # FORCE_SET
    ]
    for args in bad:
        assert not q.submit_local_ned(*args)
    assert ev(q, 0).p_ned.tolist() == before.tolist()
    assert q.rejected == len(bad) and q.queued == 0
    assert not q.submit_attitude(0, 0, 0, (math.nan, 0, 0, 0), 0.5)
    assert not q.submit_attitude(0, 0, 0, (1, 0, 0, 0), 1.5)


def test_bounded_queue() -> None:
    q = SetpointQueue(max_queued=3)
    for k in range(1, 4):
        assert q.submit_local_ned(0, k, 1, POS_ONLY, (k, 0, 0), (0, 0, 0), 0, 0)
    assert not q.submit_local_ned(0, 10, 1, POS_ONLY, (9, 0, 0), (0, 0, 0), 0, 0)
    assert q.queued == 3


def test_freshness_counts_from_newest_stamp_or_receive_time() -> None:
    q = SetpointQueue()
    assert not q.fresh(0, 1_000_000)
    assert q.submit_local_ned(1_000_000, 0, 1, POS_ONLY, (0, 0, 0), (0, 0, 0), 0, 0)
    assert q.fresh(2_000_000, 1_000_000) and not q.fresh(2_000_001, 1_000_000)
    assert q.submit_local_ned(1_000_000, 5000, 1, POS_ONLY, (0, 0, 0), (0, 0, 0), 0, 0)
    assert q.fresh(6_000_000, 1_000_000) and not q.fresh(6_000_001, 1_000_000)


def test_attitude_setpoint_decoded_to_ypr() -> None:
    q = SetpointQueue()
    roll = 0.1
    assert q.submit_attitude(0, 0, 0, (math.cos(roll / 2), math.sin(roll / 2), 0, 0), 0.4)
    a = q.advance(0)
    assert a is not None and a.attitude_ypr is not None
    np.testing.assert_allclose(a.attitude_ypr, [0, 0, roll], atol=1e-12)
    assert a.thrust_frac == 0.4
    assert not q.evaluate(0, Setpoint())  # not a position setpoint


def test_queue_against_a_sorted_model_through_wraps_and_replacements() -> None:
    """Random stamps (repeats, out of order) into a queue of 5 rows, advanced now and then:
    the queued stamps and rows are a sorted model's (same stamp: the newer row), a full queue
    refuses and changes nothing, and the rows move to the front when the end is reached."""
    rng = np.random.default_rng(7)
    q = SetpointQueue(max_queued=5)
    pending: dict[int, float] = {}
    t_now = 0
    moved = 0
    for step in range(400):
        if rng.random() < 0.3:  # the clock moves on: due rows become active
            t_now += int(rng.integers(1, 4)) * 1000
            queue_advance(q.state, q.stamps, q.rows, t_now)
            pending = {t: x for t, x in pending.items() if t > t_now}
            continue
        ms = t_now // 1000 + int(rng.integers(1, 9))
        x = float(step)
        full = len(pending) >= 5 and ms * 1000 not in pending
        tail_before = int(q.state[0]["tail"])
        ok = q.submit_local_ned(t_now, ms, 1, POS_ONLY, (x, 0, 0), (0, 0, 0), 0, 0)
        assert ok == (not full)
        if ok:
            pending[ms * 1000] = x
            moved += int(q.state[0]["tail"]) < tail_before
        h, tl = int(q.state[0]["head"]), int(q.state[0]["tail"])
        assert q.stamps[h:tl].tolist() == sorted(pending)
        assert q.rows[h:tl, 0].tolist() == [pending[t] for t in sorted(pending)]
    assert moved > 0  # (the move to the front was exercised)
