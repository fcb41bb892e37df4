"""In-process lockstep coupling of the simulator core and the autopilot core (no sockets).

The same pure cores the two processes run, stepped frame by frame in one Python process: for
Monte Carlo studies, benchmarks and figure generation where thousands of flights over UDP would
be needlessly slow. Transport is the only thing left out; scenario tests that prove the product
works use the real processes over UDP.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from autopilot.core import Autopilot
from autopilot.interfaces import AckResult, BatteryState, CommandOutcome, StatusText, VehicleCommand
from autopilot.params import ParamStore
from autopilot.plan_cache import shared_store
from autopilot.ulog import Sink
from autopilot.ulog_logger import FlightLogger
from autopilot.warmup import warm_up
from ftc_common.blas import one_blas_thread
from ftc_common.gc_pacing import GcPacer
from ftc_common.vehicle import VehicleParams, load_vehicle
from sim.config import SimConfig
from sim.physics import RigidBodyState
from sim.simulator import Simulator

NAN = math.nan


@dataclass
class FlightLog:
    """Per-frame record of truth and autopilot state (simulated time)."""

    t_s: list[float] = field(default_factory=list)
    pos_true: list[tuple[float, float, float]] = field(default_factory=list)
    vel_true: list[tuple[float, float, float]] = field(default_factory=list)
    quat_true: list[tuple[float, float, float, float]] = field(default_factory=list)
    omega_true: list[tuple[float, float, float]] = field(default_factory=list)
    pos_est: list[tuple[float, float, float]] = field(default_factory=list)
    quat_est: list[tuple[float, float, float, float]] = field(default_factory=list)
    speed_cmd: list[tuple[float, ...]] = field(default_factory=list)
    rotor_speed: list[tuple[float, ...]] = field(default_factory=list)
    torque_sp: list[tuple[float, float, float]] = field(default_factory=list)
    thrust_sp: list[float] = field(default_factory=list)
    controller: list[str] = field(default_factory=list)
    texts: list[StatusText] = field(default_factory=list)


class InProcessPair:
    """A simulator and an autopilot stepped together in lockstep. With ``prepare`` (default) the
    autopilot builds its failure controllers ahead, as its process does before the first frame
    (:meth:`~autopilot.core.Autopilot.prepare_spin`; ``prepare_s``: the wall time it took)."""

    def __init__(
        self,
        vehicle: str | VehicleParams = "eth",
        seed: int = 1,
        sim_config: SimConfig | None = None,
        params: dict[str, float] | None = None,
        model: VehicleParams | None = None,
        log: bool = True,
        prepare: bool = True,
        pace_gc: bool = False,
        ulog: Callable[[], Sink | None] | None = None,
    ) -> None:
        one_blas_thread()  # as the processes run (process-wide)
        v = load_vehicle(vehicle) if isinstance(vehicle, str) else vehicle
        self.vehicle = v
        self.sim = Simulator(v, sim_config or SimConfig(), seed)
        self.params = ParamStore()
        for k, val in (params or {}).items():
            res = self.params.set(k, val)
            if not res.ok:
                raise ValueError(f"parameter {k}={val}: {res.reason}")
        self.ap = Autopilot(model or v, self.params)
        self.prepare_s = 0.0
        self.gc_pacer = GcPacer()
        if prepare:  # as the autopilot process does before its first frame
            t0 = time.perf_counter()
            warm_up(model or v)
            for _ in self.ap.prepare_spin(shared_store()):
                pass
            self.prepare_s = time.perf_counter() - t0
            # what exists now (the prepared controllers, earlier flights' data) is kept out of the
            # cyclic collector: a generation-2 pass over it inside a frame cost 0.1-0.5 s of CPU
            gc.collect()
            gc.freeze()
        if pace_gc:
            # as the autopilot process does: the collector's passes between frames, not inside
            # them (the automatic collector stays off until close(); process-wide)
            self.gc_pacer.start()
        self.log = FlightLog() if log else None
        # ``ulog``: where the autopilot's ULog of each arming goes, as in the process
        self.ulog = FlightLogger(self.params, (model or v).n_rotors, ulog) if ulog is not None else None
        self.ulog_s = 0.0  # CPU time spent in the logger [s] (time.thread_time)

    @property
    def t_s(self) -> float:
        return self.sim.time_us * 1e-6

    def step(self) -> None:
        fr = self.sim.sensor_frame()
        bat = None
        if fr.battery is not None:
            b = fr.battery
            bat = BatteryState(b.voltage_v, b.current_a, b.remaining_pct / 100.0, b.consumed_mah)
        imu = fr.imu
        tr = fr.truth
        cmd = self.ap.on_frame(imu, fr.gps, tr, bat, fr.esc)
        for req in self.ap.sim_requests:
            p = req.params
            self.sim.inject(p[0], p[1], p[2], p[3], p[4])
        self.ap.sim_requests.clear()
        if self.log is not None:
            lg = self.log
            lg.t_s.append(tr.time_us * 1e-6)
            lg.pos_true.append(tr.pos_ned_m)
            lg.vel_true.append(tr.vel_ned_m_s)
            lg.quat_true.append(tr.quat_wxyz)
            lg.omega_true.append(tr.omega_frd_rad_s)
            st = self.ap.state
            if st is not None:
                lg.pos_est.append(st.pos_ned_m)
                lg.quat_est.append(st.quat_wxyz)
            lg.speed_cmd.append(self.ap.speed_cmd)
            lg.rotor_speed.append(tuple(float(w) for w in self.sim.state.rotor_speed_rad_s))
            lg.torque_sp.append(self.ap.wrench.torque_n_m)
            lg.thrust_sp.append(self.ap.wrench.thrust_n)
            lg.controller.append(self.ap.controller)
        if self.log is not None or self.ulog is not None:
            texts = self.ap.drain_texts()
            if self.log is not None:
                self.log.texts.extend(texts)
            if self.ulog is not None:
                t0 = time.thread_time()
                for text in texts:
                    self.ulog.text(text)
                self.ulog.on_frame(self.ap, imu)
                self.ulog_s += time.thread_time() - t0
        self.sim.advance(cmd)
        self.gc_pacer.idle()

    def close(self) -> None:
        """Close the ULog (if any); turn the automatic garbage collector back on if ``pace_gc``
        turned it off."""
        if self.ulog is not None:
            self.ulog.close()
        self.gc_pacer.stop()

    def run_for(self, seconds: float) -> None:
        end = self.sim.time_us + round(seconds * 1e6)
        while self.sim.time_us < end:
            self.step()

    def run_until(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        end = self.sim.time_us + round(timeout_s * 1e6)
        while self.sim.time_us < end:
            self.step()
            if pred():
                return True
        return False

    def command(self, command: int, *params: float, frame: int = 0) -> CommandOutcome:
        p = tuple(params) + (NAN,) * (7 - len(params)) if len(params) < 7 else tuple(params[:7])
        p7 = (p[0], p[1], p[2], p[3], p[4], p[5], p[6])
        out = self.ap.handle_command(VehicleCommand(command, p7, 255, 190, frame=frame))
        if out.pending:
            # forward the injection now and report the simulator's answer
            req = self.ap.sim_requests.pop()
            q = req.params
            res = self.sim.inject(q[0], q[1], q[2], q[3], q[4])
            return CommandOutcome(AckResult(res))
        return out

    def arm_and_takeoff(self, alt_m: float, timeout_s: float = 30.0) -> bool:
        """Wait for the pre-arm checks, arm, take off to ``alt_m`` and wait until holding."""
        self.params.set("MIS_TAKEOFF_ALT", alt_m)
        if not self.run_until(lambda: self.ap.prearm().ok, 10.0):
            return False
        if self.command(400, 1.0, 0.0).result != AckResult.ACCEPTED:
            return False
        if self.command(22).result != AckResult.ACCEPTED:
            return False
        from ftc_common.px4 import Px4Mode

        return self.run_until(
            lambda: self.ap.commander.mode == Px4Mode.AUTO_LOITER and self.ap.commander.in_air, timeout_s
        )


def quat_axis_up(n_frd: tuple[float, float, float]) -> tuple[float, float, float, float]:
    """Attitude whose body-frame vector ``n_frd`` points straight up (-z NED)."""
    import numpy as np

    from ftc_common.rotation import dcm_to_quat

    n = np.asarray(n_frd, dtype=float)
    up = np.array([0.0, 0.0, -1.0])
    ax = np.cross(n, up)
    K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    q = dcm_to_quat(np.eye(3) + K + K @ K / (1.0 + float(n @ up)))
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def spin_start(
    v: VehicleParams, failed: tuple[int, ...], rho: float, start: str, alt_m: float = 10.0
) -> tuple[RigidBodyState, tuple[float, ...]]:
    """Initial simulator state and motor controls for a rotor-loss study at ``alt_m``:
    ``start="hover"`` (level, all rotors at hover speed) or ``"eq"`` (already at the relaxed-hover
    equilibrium of the lost rotors ``failed``, 0-based, opposite ratio ``rho``)."""
    from autopilot.ftc.relaxed_hover import relaxed_hover_equilibrium

    if start == "eq":
        eq = relaxed_hover_equilibrium(v, failed, rho)
        state = RigidBodyState(
            (0.0, 0.0, -alt_m), (0.0, 0.0, 0.0), quat_axis_up(eq.n_frd), eq.omega_frd_rad_s, eq.speeds_rad_s
        )
        return state, tuple(s / v.rotor_speed_max_rad_s for s in eq.speeds_rad_s)
    wh = v.hover_speed_rad_s
    state = RigidBodyState(
        (0.0, 0.0, -alt_m), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (wh,) * v.n_rotors
    )
    return state, (wh / v.rotor_speed_max_rad_s,) * v.n_rotors
