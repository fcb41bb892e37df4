"""The set point services behind the MAVLink link: SET_POSITION_TARGET_LOCAL_NED (84) and
SET_ATTITUDE_TARGET (82) decoded into :class:`autopilot.offboard.Offboard` calls, MANUAL_CONTROL
(69) into :class:`autopilot.manual_control.ManualControl`, on the core's simulated clock. A refused
message is dropped (counted by the module) and said in a WARNING STATUSTEXT at most once per
simulated second, naming the problem; there is no ack in MAVLink."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from autopilot import streams
from autopilot.control import yaw_of
from autopilot.interfaces import Severity

if TYPE_CHECKING:
    from autopilot.core import Autopilot

MSG_MANUAL_CONTROL = 69
MSG_SET_ATTITUDE_TARGET = 82
MSG_SET_POSITION_TARGET_LOCAL_NED = 84
OFFBOARD_MESSAGES = frozenset({MSG_SET_ATTITUDE_TARGET, MSG_SET_POSITION_TARGET_LOCAL_NED, MSG_MANUAL_CONTROL})
# offboard set points are flown (autopilot/offboard.py): AUTOPILOT_VERSION says so
streams.declare_capability("offboard", streams.CAP_SET_ATTITUDE_TARGET | streams.CAP_SET_POSITION_TARGET_LOCAL_NED)
JOYSTICK_RC_IN_MODES = (1, 2, 3)  # COM_RC_IN_MODE values that take a joystick
WARN_INTERVAL_US = 1_000_000


def handle_offboard_message(core: Autopilot, m: Any) -> str:
    """Feed one decoded offboard message to the core; returns "" or why it was refused."""
    ob = core.offboard
    t = core.time_us
    mid = m.get_msgId()
    if mid == MSG_MANUAL_CONTROL:
        return _manual_control(core, m)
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


def _manual_control(core: Autopilot, m: Any) -> str:
    mc = core.manual
    t = core.time_us
    if int(m.target) not in (0, 1):
        return "MANUAL_CONTROL for another system"
    rc_mode = int(core.params.get("COM_RC_IN_MODE"))
    if rc_mode not in JOYSTICK_RC_IN_MODES:
        why = f"COM_RC_IN_MODE={rc_mode} takes no joystick (1-3 do)"
        mc.refused += 1
    else:
        why = mc.message(t, int(m.x), int(m.y), int(m.z), int(m.r))
    if why and (mc.warned_us is None or t - mc.warned_us >= WARN_INTERVAL_US):
        mc.warned_us = t
        core.say(Severity.WARNING, f"Manual control refused: {why}")
    return why
