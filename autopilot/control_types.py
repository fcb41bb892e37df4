"""Records shared by the autopilot's estimator, controllers, allocator and detector.

Frames: NED world (origin = home, z down), FRD body. Quaternions [w, x, y, z], body -> world.
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class FlightState:
    """The state the controllers fly on: the estimator's output (or ground truth when the
    SYS_GT_CTRL parameter asks for it)."""

    time_us: int
    quat_wxyz: tuple[float, float, float, float]
    omega_frd_rad_s: Vec3  # bias-corrected body rates
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    accel_frd_m_s2: Vec3  # specific force as measured (bias-corrected), body frame


@dataclass(frozen=True)
class PositionSetpoint:
    """What the commander asks of the position controller.

    ``vel_ff_ned_m_s`` is a feed-forward velocity (e.g. a climb rate during takeoff/landing);
    components set to NaN in ``pos_ned_m`` are velocity-controlled only (e.g. z during landing).
    """

    pos_ned_m: Vec3
    vel_ff_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    landing: bool = False  # descend at the land speed until touchdown
    # acceleration feed-forward on the velocity loop's output [m/s^2] (offboard); an axis whose
    # position and velocity feed-forward are both NaN has its velocity loop off: acceleration only
    acc_ff_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class WrenchSetpoint:
    """Output of the attitude/rate cascade, input of the allocator.

    thrust_n along -z_body; torques about the FRD body axes.
    """

    thrust_n: float
    torque_n_m: Vec3
