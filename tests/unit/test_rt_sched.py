"""--rt-priority (ftc_common/rt_sched.py): refused values, refused privileges, the call made."""

from __future__ import annotations

import os

import pytest

from ftc_common.rt_sched import apply_rt_priority, rt_priority_error


@pytest.mark.parametrize("prio", [-1, 100, 1000])
def test_a_priority_outside_0_99_is_refused(prio: int) -> None:
    err = rt_priority_error(prio, paced=True)
    assert err is not None and "1-99" in err and str(prio) in err


def test_a_real_time_priority_needs_a_paced_loop() -> None:
    err = rt_priority_error(10, paced=False, needs="--lockstep off")
    assert err is not None and "--lockstep off" in err
    assert rt_priority_error(0, paced=False) is None
    assert rt_priority_error(10, paced=True) is None


def test_apply_sets_sched_fifo_at_the_priority() -> None:
    calls = []
    assert apply_rt_priority(12, lambda pid, pol, p: calls.append((pid, pol, p.sched_priority))) is None
    assert calls == [(0, os.SCHED_FIFO, 12)]


def test_off_does_nothing_and_a_refused_privilege_is_said_not_raised() -> None:
    def refuse(pid: int, pol: int, p: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    assert apply_rt_priority(0, refuse) is None
    err = apply_rt_priority(5, refuse)
    assert err is not None and "CAP_SYS_NICE" in err and "normal scheduler" in err
