"""The offboard service behind the MAVLink link: SET_POSITION_TARGET_LOCAL_NED (84) and
SET_ATTITUDE_TARGET (82) decoded into :class:`autopilot.offboard.Offboard` calls on the core's
simulated clock. A refused set point is dropped (counted by the module) and said in a WARNING
STATUSTEXT at most once per simulated second, naming the problem; there is no ack in MAVLink."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from autopilot.control import yaw_of
from autopilot.interfaces import Severity

if TYPE_CHECKING:
    from autopilot.core import Autopilot

MSG_SET_ATTITUDE_TARGET = 82
MSG_SET_POSITION_TARGET_LOCAL_NED = 84
OFFBOARD_MESSAGES = frozenset({MSG_SET_ATTITUDE_TARGET, MSG_SET_POSITION_TARGET_LOCAL_NED})
WARN_INTERVAL_US = 1_000_000


def handle_offboard_message(core: Autopilot, m: Any) -> str:
    """Feed one decoded offboard message to the core; returns "" or why it was refused."""
    ob = core.offboard
    t = core.time_us
    mid = m.get_msgId()
    if mid == MSG_SET_POSITION_TARGET_LOCAL_NED:
        st = core.state
        heading = yaw_of(st.quat_wxyz) if st is not None else 0.0
        why = ob.position_target(
            t,
            int(m.type_mask),
            int(m.coordinate_frame),
            (float(m.x), float(m.y), float(m.z)),
            (float(m.vx), float(m.vy), float(m.vz)),
            (float(m.afx), float(m.afy), float(m.afz)),
            float(m.yaw),
            float(m.yaw_rate),
            heading,
        )
    elif mid == MSG_SET_ATTITUDE_TARGET:
        q = tuple(float(c) for c in m.q)
        why = ob.attitude_target(
            t,
            int(m.type_mask),
            (q[0], q[1], q[2], q[3]),
            (float(m.body_roll_rate), float(m.body_pitch_rate), float(m.body_yaw_rate)),
            float(m.thrust),
        )
    else:
        return f"message {mid} is not an offboard set point"
    if why and (ob.warned_us is None or t - ob.warned_us >= WARN_INTERVAL_US):
        ob.warned_us = t
        core.say(Severity.WARNING, f"Offboard set point refused: {why}")
    return why
