"""In-process lockstep coupling of the simulator core and the autopilot core (no sockets).

The same pure cores the two processes run, stepped frame by frame in one Python process: for
Monte Carlo studies, benchmarks and figure generation where thousands of flights over UDP would
be needlessly slow. Transport is the only thing left out; scenario tests that prove the product
works use the real processes over UDP.
"""

from __future__ import annotations

import copy
import gc
import itertools
import math
import time
from collections.abc import Callable, Iterator, Mapping, MutableMapping
from operator import itemgetter
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from autopilot.control_types import FlightState, WrenchSetpoint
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
from sim.sensors import TruthValues
from sim.simulator import Simulator

NAN = math.nan
PREPARED_KEEP = 8  # prepared autopilot cores kept per process for ``reuse_prepared``
# process-wide: (model, parameters set) -> a prepared autopilot core before its first frame
_prepared: dict[tuple[object, ...], Autopilot] = {}
_warmed: set[VehicleParams] = set()  # models whose kernels this process has warmed up


_T = TypeVar("_T")


class _CopiedOnUse(MutableMapping[Any, Any]):
    """A deep copy of the mapping ``src`` whose values are copied when first read (with
    ``memo``, the memo of the deep copy that made this one: a value copied later is the value
    the one-pass copy would have made, provided nothing reachable from ``src`` changed since)."""

    def __init__(self, src: Mapping[Any, Any], memo: dict[int, Any]) -> None:
        self._src = src
        self._memo = memo
        self._pending: dict[Any, None] = dict.fromkeys(src)  # keys not copied yet (iterating src copies nothing)
        self._done: dict[Any, Any] = {}

    def __getitem__(self, key: Any) -> Any:
        if key in self._done:
            return self._done[key]
        if key not in self._pending:
            raise KeyError(key)
        value = self._done[key] = copy.deepcopy(self._src[key], self._memo)
        del self._pending[key]
        return value

    def __setitem__(self, key: Any, value: Any) -> None:
        self._pending.pop(key, None)
        self._done[key] = value

    def __delitem__(self, key: Any) -> None:
        if key in self._done:
            del self._done[key]
        else:
            del self._pending[key]

    def __iter__(self) -> Iterator[Any]:
        return iter([*self._done, *self._pending])

    def __len__(self) -> int:
        return len(self._done) + len(self._pending)

    def __deepcopy__(self, memo: dict[int, Any]) -> dict[Any, Any]:
        return {k: copy.deepcopy(self[k], memo) for k in list(self)}


def copy_kept(obj: _T, cores: tuple[Autopilot, ...]) -> _T:
    """``copy.deepcopy(obj)``, except that the failure controllers the autopilot ``cores`` (reached
    from ``obj``) prepared ahead are copied when the copy's core first takes one (at a switch:
    one or two of its 6 losses, 7 MPCs each, in a flight; each MPC's OSQP set up anew): 3-6 ms
    instead of 40-75 ms for a copy of a prepared core (measured at load 9). The copy flies as a one-pass copy, bit for
    bit, provided ``obj`` does not fly on: for an object kept as the start of copies (a prepared
    core, a campaign flight kept at its onset)."""
    memo: dict[int, Any] = {}
    for ap in cores:
        ready = getattr(ap, "_spin_ready", None)
        if isinstance(ready, Mapping) and ready:
            memo[id(ready)] = _CopiedOnUse(ready, memo)
    return copy.deepcopy(obj, memo)


# a frame's autopilot record in a FlightLog: (state or None, speed_cmd, rotor speeds, wrench, controller)
ApRow = tuple[FlightState | None, tuple[float, ...], tuple[float, ...], WrenchSetpoint, str]


class FlightLog:
    """Per-frame record of truth and autopilot state (simulated time).

    A frame appends its ground truth (the simulator's :data:`~sim.sensors.TruthValues`, the
    fields of :class:`~ftc_common.messages.GroundTruth` in order) and, with ``autopilot`` (the
    default), one tuple of the autopilot's state, commands, the true rotor speeds, its wrench set
    point and controller: two appends a frame, the records the frame made anyway (all immutable).
    The columns (``t_s``, ``pos_true``, ... as lists, one item per frame; ``pos_est`` /
    ``quat_est`` on the frames that had an estimate) are built when read, extended from the frames
    appended since the last read (so that a per-frame predicate reading one costs O(1) a frame)."""

    def __init__(self, autopilot: bool = True) -> None:
        self.autopilot = autopilot
        self.truth_rows: list[TruthValues] = []
        self.ap_rows: list[ApRow] = []
        self.texts: list[StatusText] = []
        self._cols: dict[str, list[Any]] = {}
        self._done: dict[str, int] = {}

    def __deepcopy__(self, memo: dict[int, Any]) -> FlightLog:
        """A copy with its own lists (the rows are immutable: shared)."""
        new = FlightLog(self.autopilot)
        memo[id(self)] = new
        new.truth_rows = list(self.truth_rows)
        new.ap_rows = list(self.ap_rows)
        new.texts = list(self.texts)
        return new

    def _column(self, name: str, rows: list[Any], get: Callable[[Any], Any], skip_none: bool = False) -> list[Any]:
        col = self._cols.get(name)
        if col is None:
            col = self._cols[name] = []
        k = self._done.get(name, 0)
        if k < len(rows):
            new = rows[k:]
            if skip_none:
                col.extend(get(r) for r in new if r[0] is not None)
            else:
                col.extend(map(get, new))
            self._done[name] = len(rows)
        return col

    def _ap(self, name: str, get: Callable[[ApRow], Any], skip_none: bool = False) -> list[Any]:
        if not self.autopilot:
            raise ValueError(f"FlightLog.{name}: this log records the ground truth only (autopilot=False)")
        return self._column(name, self.ap_rows, get, skip_none)

    _TRUTH_FIELDS = {"pos_true": (3, 3), "vel_true": (4, 3), "quat_true": (1, 4), "omega_true": (2, 3)}

    def truth_array(self, name: str, start: int = 0) -> npt.NDArray[np.float64]:
        """``np.array(getattr(log, name)[start:])`` for a ground-truth column (``t_s``,
        ``pos_true``, ``vel_true``, ``quat_true``, ``omega_true``), the same values, made from
        the rows in one pass (no column lists: 2-3x faster for a flight's 8,000 frames)."""
        rows = self.truth_rows[start:] if start else self.truth_rows
        if name == "t_s":
            us = np.fromiter(map(itemgetter(0), rows), dtype=np.int64, count=len(rows))
            return np.multiply(us, 1e-6, dtype=np.float64)
        if name not in self._TRUTH_FIELDS:
            raise ValueError(f"FlightLog.truth_array: no ground-truth column {name!r}")
        i, width = self._TRUTH_FIELDS[name]
        flat = np.fromiter(
            itertools.chain.from_iterable(map(itemgetter(i), rows)), dtype=np.float64, count=width * len(rows)
        )
        return flat.reshape(len(rows), width)

    @property
    def t_s(self) -> list[float]:
        """Simulated time of each frame [s]."""
        return self._column("t_s", self.truth_rows, lambda r: r[0] * 1e-6)

    @property
    def pos_true(self) -> list[tuple[float, float, float]]:
        """True position NED [m]."""
        return self._column("pos_true", self.truth_rows, lambda r: r[3])

    @property
    def vel_true(self) -> list[tuple[float, float, float]]:
        """True velocity NED [m/s]."""
        return self._column("vel_true", self.truth_rows, lambda r: r[4])

    @property
    def quat_true(self) -> list[tuple[float, float, float, float]]:
        """True attitude, quaternion wxyz body FRD to NED."""
        return self._column("quat_true", self.truth_rows, lambda r: r[1])

    @property
    def omega_true(self) -> list[tuple[float, float, float]]:
        """True body rates FRD [rad/s]."""
        return self._column("omega_true", self.truth_rows, lambda r: r[2])

    @property
    def pos_est(self) -> list[tuple[float, float, float]]:
        """The autopilot's position NED [m] (frames with an estimate only)."""
        return self._ap("pos_est", lambda r: r[0].pos_ned_m, skip_none=True)  # type: ignore[union-attr]

    @property
    def quat_est(self) -> list[tuple[float, float, float, float]]:
        """The autopilot's attitude, quaternion wxyz (frames with an estimate only)."""
        return self._ap("quat_est", lambda r: r[0].quat_wxyz, skip_none=True)  # type: ignore[union-attr]

    @property
    def speed_cmd(self) -> list[tuple[float, ...]]:
        """Commanded rotor speeds [rad/s]."""
        return self._ap("speed_cmd", lambda r: r[1])

    @property
    def rotor_speed(self) -> list[tuple[float, ...]]:
        """True rotor speeds at the frame's time [rad/s]."""
        return self._ap("rotor_speed", lambda r: r[2])

    @property
    def torque_sp(self) -> list[tuple[float, float, float]]:
        """The autopilot's torque set point FRD [N m]."""
        return self._ap("torque_sp", lambda r: r[3].torque_n_m)

    @property
    def thrust_sp(self) -> list[float]:
        """The autopilot's thrust set point [N]."""
        return self._ap("thrust_sp", lambda r: r[3].thrust_n)

    @property
    def controller(self) -> list[str]:
        """The controller flown (nominal, ftc_partial, mpc_spin, ...)."""
        return self._ap("controller", lambda r: r[4])


class InProcessPair:
    """A simulator and an autopilot stepped together in lockstep. With ``prepare`` (default) the
    autopilot builds its failure controllers ahead, as its process does before the first frame
    (:meth:`~autopilot.core.Autopilot.prepare_spin`; ``prepare_s``: the wall time it took).

    ``reuse_prepared`` (with ``prepare``; for many flights in one process, e.g. a campaign's
    worker): the autopilot core is a copy of one prepared before for the same model and
    parameters (kept per process, :data:`PREPARED_KEEP` of them), taken before its first frame: a
    copy flies as the original (its MPCs are set up anew, unsolved, when it takes one:
    :func:`copy_kept`), for a few ms of CPU instead of the ~0.25 s the preparation takes. The
    kernels' warm-up runs once per process and model either way (again it would find everything
    compiled)."""

    def __init__(
        self,
        vehicle: str | VehicleParams = "eth",
        seed: int = 1,
        sim_config: SimConfig | None = None,
        params: dict[str, float] | None = None,
        model: VehicleParams | None = None,
        log: bool | str = True,
        prepare: bool = True,
        pace_gc: bool = False,
        ulog: Callable[[], Sink | None] | None = None,
        reuse_prepared: bool = False,
    ) -> None:
        one_blas_thread()  # as the processes run (process-wide)
        v = load_vehicle(vehicle) if isinstance(vehicle, str) else vehicle
        self.vehicle = v
        self.sim = Simulator(v, sim_config or SimConfig(), seed)
        m = model or v
        key = (m, tuple(sorted((params or {}).items())))
        ready = _prepared.get(key) if prepare and reuse_prepared else None
        self.prepare_s = 0.0
        self.gc_pacer = GcPacer()
        t0 = time.perf_counter()
        if ready is not None:
            self.ap = copy_kept(ready, (ready,))
            self.params = self.ap.params
        else:
            self.params = ParamStore()
            for k, val in (params or {}).items():
                res = self.params.set(k, val)
                if not res.ok:
                    raise ValueError(f"parameter {k}={val}: {res.reason}")
            self.ap = Autopilot(m, self.params)
        if prepare:  # as the autopilot process does before its first frame
            if m not in _warmed:
                warm_up(m)
                _warmed.add(m)
            if ready is None:
                for _ in self.ap.prepare_spin(shared_store()):
                    pass
                if reuse_prepared:
                    while len(_prepared) >= PREPARED_KEEP:
                        _prepared.pop(next(iter(_prepared)))
                    _prepared[key] = copy.deepcopy(self.ap)
            self.prepare_s = time.perf_counter() - t0
            # what exists now (the prepared controllers, earlier flights' data) is kept out of the
            # cyclic collector: a generation-2 pass over it inside a frame cost 0.1-0.5 s of CPU
            gc.collect()
            gc.freeze()
        if pace_gc:
            # as the autopilot process does: the collector's passes between frames, not inside
            # them (the automatic collector stays off until close(); process-wide)
            self.gc_pacer.start()
        # ``log``: True records truth and the autopilot (:class:`FlightLog`), "truth" the ground truth only
        self.log = FlightLog(autopilot=log != "truth") if log else None
        self._pace_gc = pace_gc
        # ``ulog``: where the autopilot's ULog of each arming goes, as in the process
        self.ulog = FlightLogger(self.params, (model or v).n_rotors, ulog) if ulog is not None else None
        self.ulog_s = 0.0  # CPU time spent in the logger [s] (time.thread_time)

    @property
    def t_s(self) -> float:
        return self.sim.time_us * 1e-6

    def step(self) -> None:
        """One frame: the simulator's frame to the autopilot, its requests to the simulator, the
        log and the texts, the simulator advanced with the autopilot's answer."""
        sim = self.sim
        ap = self.ap
        fr = sim.sensor_frame()
        b = fr.battery
        bat = None if b is None else BatteryState(b.voltage_v, b.current_a, b.remaining_pct / 100.0, b.consumed_mah)
        imu = fr.imu
        cmd = ap.on_frame(imu, fr.gps, fr.truth, bat, fr.esc)
        reqs = ap.sim_requests
        if reqs:
            for req in reqs:
                p = req.params
                sim.inject(p[0], p[1], p[2], p[3], p[4])
            reqs.clear()
        lg = self.log
        if lg is not None:
            lg.truth_rows.append(fr.truth_values)
            if lg.autopilot:
                lg.ap_rows.append((ap.state, ap.speed_cmd, sim.rotor_speeds(), ap.wrench, ap.controller))
        ulog = self.ulog
        if lg is not None or ulog is not None:
            com = ap.commander
            # (drain_texts only when a text is waiting: the usual frame has none)
            texts = ap.drain_texts() if ap.texts or com.texts or com.nav.texts else []
            if lg is not None and texts:
                lg.texts.extend(texts)
            if ulog is not None:
                t0 = time.thread_time()
                for text in texts:
                    ulog.text(text)
                ulog.on_frame(ap, imu)
                self.ulog_s += time.thread_time() - t0
        sim.advance(cmd)
        if self._pace_gc:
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
