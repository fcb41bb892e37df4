"""Warm-up before the first frame: every numba kernel and solver set-up the flight can need is
run once on scratch objects, so that no frame pays a first-use cost.

numba compiles (or loads from its on-disk cache) a kernel at its first call: 50-200 ms from the
cache, seconds when it compiles. In lockstep that only slows the run down; free-running
(``--lockstep off``) the simulator does not wait, and the first takeoff frame (allocator), the
first frame in the air (fault detector) or the switch after a complete loss (the spin-up plan,
the MPC's OSQP set-up) would each hold the motors for that long. A flight computer initialises
before it flies; so does the autopilot process, before its first packet to the simulator (the
free-running simulator's clock starts with that packet).
"""

from __future__ import annotations

from autopilot.allocation import Allocator
from autopilot.control import euler_of, nominal_wrench
from autopilot.control_types import FlightState, PositionSetpoint, WrenchSetpoint
from autopilot.core import Autopilot
from autopilot.estimator import PositionEstimator, PositionNoise
from autopilot.fdi import FdiConfig, RotorFaultDetector
from autopilot.ftc.spin_controller import SpinConfig, SpinController
from autopilot.params import ParamStore
from ftc_common.messages import GpsFix, ImuFrame
from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams

WARM_FRAMES = 3
ZERO = (0.0, 0.0, 0.0)


def warm_up(model: VehicleParams) -> None:
    """Run the frame path (a scratch autopilot core on synthetic sensor frames, the control
    cascade), the position filter's kernels (GPS and baro fused), the allocator (nominal and partial), the rotor fault
    detector (in the air) and the spinning controller's MPC after a loss of rotor 1 (OSQP set-up
    and solves) on scratch objects for ``model``; nothing of the flight's state is touched. The
    planned spin-up is not run here: planning once costs more than a second of wall time (its
    cost at the switch is what the frame budget reports)."""
    # the frame path on a scratch core: estimator (both filters), sensor checks, commander
    ap = Autopilot(model, ParamStore())
    for k in range(2 * WARM_FRAMES):
        imu = ImuFrame(k * 4000, (0.0, 0.0, -GRAVITY_M_S2), ZERO, (0.2, 0.0, 0.4), 1013.25, 0.0, 20.0, 0x1FFF)
        gps = GpsFix(k * 4000, 47.0, 8.0, 400.0, ZERO, 0.5, 0.8, 3, 10)
        ap.on_frame(imu, gps)
    st = FlightState(4000, (1.0, 0.0, 0.0, 0.0), ZERO, (0.0, 0.0, -10.0), ZERO, (0.0, 0.0, -GRAVITY_M_S2))
    for _ in range(WARM_FRAMES):  # the cascade (the core runs it only when flying)
        hold = PositionSetpoint((0.0, 0.0, -10.0))
        att_sp = ap.pos_ctrl.update(st, hold, 0.004)
        ap.pos_ctrl.update_cascade(st, hold, 0.004, ap.att_ctrl, ap.rate_ctrl)
        nominal_wrench(att_sp, st, ap.att_ctrl, ap.rate_ctrl, 0.004)
        # the loops on their own (offboard attitude / rates, the autotuner's relay)
        ap.att_ctrl.update(st.quat_wxyz, att_sp.quat_wxyz, 0.004)
        ap.rate_ctrl.update(ZERO, ZERO, 0.004, (0, 0.0))
        euler_of(st.quat_wxyz)
    pos = PositionEstimator(PositionNoise())
    pos.reset(ZERO, ZERO)
    for _ in range(WARM_FRAMES):
        pos.predict(0.004, ZERO)
        pos.update_gps(ZERO, ZERO, True)
        pos.update_baro(0.0, True)

    n = model.n_rotors
    hover_n = model.weight_n
    alloc = Allocator(model)
    wrench = WrenchSetpoint(hover_n, (0.0, 0.0, 0.0))
    alloc.allocate(wrench)
    alloc.allocate_commands(wrench)
    alloc.allocate(wrench, (0.5,) + (1.0,) * (n - 1))
    alloc.allocate(wrench, (0.5,) + (1.0,) * (n - 1), keep_yaw=False)

    det = RotorFaultDetector(model, FdiConfig())
    w = (model.hover_speed_rad_s,) * n
    for k in range(WARM_FRAMES):
        det.update(k * 4000, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665), w, True)

    spin = SpinController(model, (0,), SpinConfig(spinup_plan=False))
    sp = PositionSetpoint((0.0, 0.0, -10.0))
    for k in range(WARM_FRAMES):
        st = FlightState(k * 4000, (1.0, 0.0, 0.0, 0.0), ZERO, (0.0, 0.0, -10.0), ZERO, (0.0, 0.0, -9.80665))
        spin.update(st, sp, 0.004)
