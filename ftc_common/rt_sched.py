"""Real-time scheduling of a free-running process (``--rt-priority N``): the frames keep their
deadlines on a busy machine.

On a shared machine a process with its 4 ms frame waits for a core behind everything else
(measured at load 6-14 on the 2-core VM: 3-84 % of the free-running frames stepped without a new
command, the frames late by preemption, the compute itself at most 2.4 ms). A flight computer's
control task runs at a real-time priority, and PX4's POSIX build spawns its tasks with
``SCHED_FIFO`` by default. :func:`apply_rt_priority` puts the calling process in ``SCHED_FIFO`` at
priority N (1-99) so that it runs as soon as its frame is due; N = 0 (the default) leaves it in the
normal scheduler.

Only for paced loops (free-running, or an autopilot at ``--speed`` > 0): a ``SCHED_FIFO`` process
that never sleeps (lockstep at ``--speed 0``) would hold its core against everything else but the
kernel's real-time throttling (5 % of each second); :func:`rt_priority_error` refuses that. It needs
the privilege (root, or ``CAP_SYS_NICE``); without it the process says so and goes on in the
normal scheduler (PX4 does the same when it may not use real-time priorities).
"""

from __future__ import annotations

import os
from collections.abc import Callable

RT_PRIORITY_MAX = 99  # Linux SCHED_FIFO priorities 1-99


def rt_priority_error(priority: int, paced: bool, needs: str = "--speed > 0") -> str | None:
    """Why ``--rt-priority priority`` is refused (None: accepted); ``paced``: the loop sleeps
    between frames (free-running, or ``--speed`` > 0); ``needs``: what the process's command line
    must say for that (named in the refusal)."""
    if not 0 <= priority <= RT_PRIORITY_MAX:
        return f"--rt-priority must be 0 (off) or a SCHED_FIFO priority 1-{RT_PRIORITY_MAX}, got {priority}"
    if priority > 0 and not paced:
        return (
            f"--rt-priority needs a paced loop ({needs}): a process that never sleeps (lockstep at --speed 0) "
            "would hold its core at a real-time priority against everything else"
        )
    return None


def apply_rt_priority(
    priority: int,
    setter: Callable[[int, int, os.sched_param], None] | None = None,
) -> str | None:
    """Put this process in ``SCHED_FIFO`` at ``priority`` (0: nothing). Returns None on success or
    when off, else the reason it was refused (the process stays in the normal scheduler).
    ``setter`` is ``os.sched_setscheduler`` (injected for tests)."""
    if priority <= 0:
        return None
    set_sched = setter if setter is not None else getattr(os, "sched_setscheduler", None)
    policy = getattr(os, "SCHED_FIFO", None)
    if set_sched is None or policy is None:
        return "real-time scheduling is not available on this system"
    try:
        set_sched(0, policy, os.sched_param(priority))
    except PermissionError:
        return f"SCHED_FIFO priority {priority} refused: needs root or CAP_SYS_NICE; running in the normal scheduler"
    except OSError as e:
        return f"SCHED_FIFO priority {priority} refused ({e}); running in the normal scheduler"
    return None
