"""Warm-up before the first frame: every numba kernel and solver set-up the flight can need is
run once on scratch objects, so that no frame pays a first-use cost.

numba compiles (or loads from its on-disk cache) a kernel at its first call: 50-200 ms from the
cache, seconds when it compiles. In lockstep that only slows the run down; free-running
(``--lockstep off``) the simulator does not wait, and the first takeoff frame (allocator), the
first frame in the air (fault detector) or the switch after a complete loss (the spin-up plan,
the MPC's OSQP set-up) would each hold the motors for that long. A flight computer initialises
before it flies; so does the autopilot process, before its first packet to the simulator (the
free-running simulator's clock starts with that packet).

A first run compiles about 30 s of CPU time of kernels, one after the other (numba compiles on
one thread). ``warm_up(model, parallel=True)`` (the autopilot process) splits that in two when
the cache is cold and the machine has a core to spare (see :func:`start_helper`): a forked
helper process compiles the rotor fault detector's, the spin-up planner's and the spinning
controller's frame kernels into numba's on-disk cache (:func:`_compile_part_b`) while this
process compiles the rest (:func:`_warm_part_a`: Hildreth's kernel, the spinning frame's second
kernel and the first one's callees first, which the helper then finds in the cache, then the
frame path; the two halves 17.3 and 16.5 s of CPU at a load of 15); then this process runs the
whole warm-up as before and loads the helper's kernels from the cache. The kernels and what
they compute are the same either way (the cache holds what a compile here would give); a helper
that fails only costs its time (this process compiles what is missing itself).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from collections.abc import Callable

import numpy as np

from autopilot.allocation import Allocator
from autopilot.control import euler_of, nominal_wrench
from autopilot.control_types import FlightState, PositionSetpoint, WrenchSetpoint
from autopilot.core import Autopilot
from autopilot.estimator import PositionEstimator, PositionNoise
from autopilot.fdi import FdiConfig, RotorFaultDetector, _fdi_kernel
from autopilot.ftc.hildreth import hildreth_qp
from autopilot.ftc.spin_controller import (
    SpinConfig,
    SpinController,
    _command_step,
    _force_model,
    _frame_step,
    _rotor_commands,
)
from autopilot.ftc.spinup_plan import _step, hover_forces
from autopilot.params import ParamStore
from ftc_common.messages import GpsFix, ImuFrame
from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams

WARM_FRAMES = 3
ZERO = (0.0, 0.0, 0.0)


def _cached(kernels: tuple[object, ...]) -> bool | None:
    """Whether numba's on-disk cache holds an entry for the current source of every kernel in
    ``kernels`` (its index file; None when that cannot be told, e.g. caching off or another
    numba)."""
    try:
        return all(bool(k._cache._cache_file._load_index()) for k in kernels)  # type: ignore[attr-defined]
    except (AttributeError, OSError, ValueError, EOFError):
        return None


def _compile_part_b(model: VehicleParams) -> None:
    """What the helper compiles: the rotor fault detector (in the air) and the spin-up planner's
    model step and motor model (the planning and the rehearsal of a loss, :meth:`Autopilot.prepare_spin`),
    Hildreth's kernel and the spinning controller's frame kernels; on scratch objects. Hildreth's
    and the second spinning-frame kernel (:func:`_warm_spin_command`) come last: the autopilot
    process compiles them first in its half (:func:`_warm_part_a`), so that the helper loads them
    from the cache by then."""
    n = model.n_rotors
    det = RotorFaultDetector(model, FdiConfig())
    w = (model.hover_speed_rad_s,) * n
    for k in range(WARM_FRAMES):
        det.update(k * 4000, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665), w, True)
    if n == 4:
        planner = SpinController(model, (0,), SpinConfig(spinup_plan=False)).planner
        f = hover_forces(model)[1:]
        planner.step(np.zeros(21), f)
        planner.motor(f, f, 0.004)
    # Hildreth's kernel (FTC_MPC_SOLVER 1, settable in flight): a constrained 2-variable QP
    hildreth_qp(np.eye(2), np.array([-1.0, -1.0]), np.eye(2), np.array([0.5, 0.5]))
    # the spinning controller's frame kernels (the MPC frame, the switch, the planned frame)
    _warm_spin_update(model)
    _warm_spin_frame(model)


def _warm_spin_update(model: VehicleParams) -> None:
    """The spinning MPC frame after a loss of rotor 1 (OSQP set-up and solves) on scratch objects."""
    spin = SpinController(model, (0,), SpinConfig(spinup_plan=False))
    sp = PositionSetpoint((0.0, 0.0, -10.0))
    for k in range(WARM_FRAMES):
        st = FlightState(k * 4000, (1.0, 0.0, 0.0, 0.0), ZERO, (0.0, 0.0, -10.0), ZERO, (0.0, 0.0, -9.80665))
        spin.update(st, sp, 0.004)


def _refresh_numba() -> None:
    """Initialise numba's target (its registries; it also imports scipy.linalg for BLAS), which
    the first compile or cache load in a process does (about 0.5 s): once, before a fork."""
    try:
        from numba.core.registry import cpu_target

        cpu_target.target_context.refresh()
    except (ImportError, AttributeError):
        pass


def start_helper(
    model: VehicleParams,
    kernels: tuple[object, ...] = (_fdi_kernel, _step, _frame_step),
    target: Callable[[VehicleParams], None] = _compile_part_b,
    need_free_core: bool = True,
) -> multiprocessing.process.BaseProcess | None:
    """Fork the helper that runs ``target`` (:func:`_compile_part_b`: numba compiles its kernels
    into its on-disk cache), if the cache does not hold ``kernels`` yet and the machine has a core
    to spare: more than one, and (``need_free_core``) a 1-minute load average below the cores
    minus one (on a busy machine the helper only adds its share of compiles both halves need,
    2-4 s of CPU, measured: no gain at a load of 3 on 2 cores). None otherwise."""
    cores = os.cpu_count() or 1
    if _cached(kernels) is not False or cores < 2:
        return None
    if need_free_core and os.getloadavg()[0] > cores - 1:
        return None
    if "fork" not in multiprocessing.get_all_start_methods():
        return None
    _refresh_numba()
    try:
        proc = multiprocessing.get_context("fork").Process(target=target, args=(model,), name="ftc-warmup", daemon=True)
        proc.start()
    except OSError:
        return None
    return proc


def warm_up(model: VehicleParams, parallel: bool = False, need_free_core: bool = True) -> None:
    """``parallel``: with a cold cache, compile part of the kernels in a forked helper process
    meanwhile (see the module's docstring; only where this process may fork: no threads of its
    own that hold locks, e.g. the autopilot process before its links start; ``need_free_core``:
    as :func:`start_helper`'s, False for a benchmark of the split on a busy machine).

    Run the frame path (a scratch autopilot core on synthetic sensor frames, the control
    cascade), the position filter's kernels (GPS and baro fused), the allocator (nominal and partial), the rotor fault
    detector (in the air) and the spinning controller's MPC after a loss of rotor 1 (OSQP set-up
    and solves) on scratch objects for ``model``; nothing of the flight's state is touched. The
    planned spin-up is not run here: planning once costs more than a second of wall time (its
    cost at the switch is what the frame budget reports)."""
    helper = start_helper(model, need_free_core=need_free_core) if parallel else None
    if helper is not None:
        print("autopilot: compiling the flight kernels (numba, once: they are cached), in two processes", flush=True)
        t0 = time.perf_counter()
    _warm_part_a(model)
    if helper is not None:
        helper.join()
        if helper.exitcode != 0:
            print(f"autopilot: the kernel-compiling helper stopped (exit code {helper.exitcode})", file=sys.stderr)
    _compile_part_b(model)  # from the cache when the helper compiled it
    if helper is not None:
        print(f"autopilot: flight kernels ready in {time.perf_counter() - t0:.1f} s", flush=True)


def _warm_spin_frame(model: VehicleParams) -> None:
    """The spinning controller's kernels that a flight calls from Python at the switch or in a
    planned spin-up frame (the priming at the switch: outer loops, axis error, model state; the
    planned frame's force model and rotor commands) and the MPC's own entry points (a solve with
    a replaced upper limit, the cost), on scratch objects; the MPC frame's kernels run in
    :func:`warm_up`'s frames."""
    if model.n_rotors != 4:
        return
    spin = SpinController(model, (0,), SpinConfig(spinup_plan=False))
    st = FlightState(0, (1.0, 0.0, 0.0, 0.0), ZERO, (0.0, 0.0, -10.0), ZERO, (0.0, 0.0, -GRAVITY_M_S2))
    sp = PositionSetpoint((0.0, 0.0, -10.0))
    spin.prime(st, sp, (model.hover_speed_rad_s,) * model.n_rotors)
    f = spin._f_bar.copy()
    _force_model(spin._f_hat, f, 0.1)
    _rotor_commands(
        f, spin._ctrl_idx, spin._failed_idx, model.thrust_coeff_n_s2, model.rotor_speed_min_rad_s,
        model.rotor_speed_max_rad_s, spin._forces, spin._speeds,
    )  # fmt: skip
    mpc = spin.mpc
    x = np.zeros(mpc.A.shape[0])
    mpc.solve(x, spin._u_prev, spin._u_max)
    mpc._first_move_inside(np.zeros(mpc.n_eta), spin._u_prev, spin._u_max)
    land = PositionSetpoint((0.0, 0.0, float("nan")), landing=True)
    for _ in range(WARM_FRAMES):
        spin.update(st, land, 0.004)


def _warm_spin_command(model: VehicleParams) -> None:
    """The spinning MPC frame's second kernel (after the QP: the first move, its clipping, the
    force model and the rotor commands, :func:`~autopilot.ftc.spin_controller._command_step`)
    called as :meth:`SpinController.update` calls it, on a scratch controller after a loss of
    rotor 1, in both of its modes (the slow-spin limit or not)."""
    if model.n_rotors != 4:
        return
    spin = SpinController(model, (0,), SpinConfig(spinup_plan=False))
    eta = np.zeros(spin.mpc.n_eta)
    for slow in (False, True):
        _command_step(
            spin._l0 @ eta, eta, spin._u_prev, spin._lims, slow, spin._f_bar, spin._f_hat, 0.1, spin._ctrl_idx,
            spin._failed_idx, model.thrust_coeff_n_s2, model.rotor_speed_min_rad_s, model.rotor_speed_max_rad_s,
            spin._forces, spin._speeds,
        )  # fmt: skip


def _warm_part_a(model: VehicleParams) -> None:
    """This process's part of a cold compile: first kernels of the failure controllers that the
    helper's part also runs, later (it then loads them from the cache: the halves' CPU balanced,
    :func:`warm_up`): Hildreth's, the spinning MPC frame's second kernel and the first one's
    callees that the switch calls on their own; then the frame path on a scratch core and the
    allocator."""
    # Hildreth's kernel (FTC_MPC_SOLVER 1, settable in flight): a constrained 2-variable QP
    hildreth_qp(np.eye(2), np.array([-1.0, -1.0]), np.eye(2), np.array([0.5, 0.5]))
    _warm_spin_command(model)
    if model.n_rotors == 4:  # the priming at the switch: the MPC frame's outer loops, axis error, model state
        spin = SpinController(model, (0,), SpinConfig(spinup_plan=False))
        st = FlightState(0, (1.0, 0.0, 0.0, 0.0), ZERO, (0.0, 0.0, -10.0), ZERO, (0.0, 0.0, -GRAVITY_M_S2))
        spin.prime(st, PositionSetpoint((0.0, 0.0, -10.0)), (model.hover_speed_rad_s,) * model.n_rotors)
    # the frame path on a scratch core: estimator (both filters), sensor checks, commander
    ap = Autopilot(model, ParamStore())
    for k in range(2 * WARM_FRAMES):
        imu = ImuFrame(k * 4000, (0.0, 0.0, -GRAVITY_M_S2), ZERO, (0.2, 0.0, 0.4), 1013.25, 0.0, 20.0, 0x1FFF)
        gps = GpsFix(k * 4000, 47.0, 8.0, 400.0, ZERO, 0.5, 0.8, 3, 10)
        ap.on_frame(imu, gps)
    st = FlightState(4000, (1.0, 0.0, 0.0, 0.0), ZERO, (0.0, 0.0, -10.0), ZERO, (0.0, 0.0, -GRAVITY_M_S2))
    partial = (0.5,) + (1.0,) * (model.n_rotors - 1)
    for _ in range(WARM_FRAMES):  # the cascade (the core runs it only when flying)
        hold = PositionSetpoint((0.0, 0.0, -10.0))
        att_sp = ap.pos_ctrl.update(st, hold, 0.004)
        ap.pos_ctrl.update_allocate(st, hold, 0.004, ap.att_ctrl, ap.rate_ctrl, ap.allocator)
        ap.pos_ctrl.update_allocate(st, hold, 0.004, ap.att_ctrl, ap.rate_ctrl, ap.allocator, partial)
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


def main(argv: list[str] | None = None) -> int:
    """``python -m autopilot.warmup [--vehicle eth]``: compile (or load) the autopilot's kernels
    and prepare its failure controllers with the default parameters, as a start does (the spin-up
    plans it lacks are computed into the user's store), and say how long it took."""
    import argparse

    from autopilot.plan_cache import DiskPlanCache, default_dir
    from ftc_common.blas import one_blas_thread
    from ftc_common.vehicle import VehicleFileError, load_vehicle

    ap = argparse.ArgumentParser(prog="python -m autopilot.warmup", description=main.__doc__)
    ap.add_argument("--vehicle", default="eth", help="preset name or vehicle TOML file")
    args = ap.parse_args(argv)
    one_blas_thread()
    try:
        model = load_vehicle(args.vehicle)
    except VehicleFileError as e:
        print(f"autopilot.warmup: vehicle refused: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    warm_up(model, parallel=True)
    t1 = time.perf_counter()
    cache = DiskPlanCache(default_dir())
    for _ in Autopilot(model, ParamStore()).prepare_spin(cache):
        pass
    print(
        f"autopilot: kernels ready in {t1 - t0:.1f} s, failure controllers in {time.perf_counter() - t1:.1f} s "
        f"({cache.saved} spin-up plan(s) computed, {cache.loaded} loaded)",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
