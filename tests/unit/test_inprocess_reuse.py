"""What the campaign's flights share (issue 15): the in-process pair's log built on read, a
prepared autopilot core copied instead of prepared again, faults scheduled into a simulator after
its start, and a flight flown on from a copy of another at its onset: each gives the same flight,
bit for bit, as the plain way."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

import gcs_tools.campaign as campaign
from ftc_common.messages import ActuatorCommand
from ftc_common.vehicle import load_vehicle
from gcs_tools.campaign import Flight, prefix_key, run_flight
from gcs_tools.flight_metrics import DetectionTracker
from gcs_tools.inprocess import InProcessPair, _CopiedOnUse, copy_kept
from sim.config import SimConfig, WindConfig
from sim.faults import FailureType, FailureUnit, ScheduledFault
from sim.simulator import Simulator


def test_flight_log_columns_are_the_frames_values_and_grow_as_read() -> None:
    pair = InProcessPair("eth", seed=2, prepare=False)
    truths, rotors, cmds = [], [], []
    lg = pair.log
    assert lg is not None
    for k in range(300):
        if k == 100:
            pair.ap.prearm()  # (nothing logged by it)
        truths.append(pair.sim.sensor_frame().truth)
        rotors.append(tuple(float(w) for w in pair.sim.state.rotor_speed_rad_s))
        pair.step()
        cmds.append(pair.ap.speed_cmd)
        if k == 150:  # a column read midway goes on growing with the frames after
            assert len(lg.t_s) == 151 and len(lg.rotor_speed) == 151
    assert lg.t_s == [t.time_us * 1e-6 for t in truths]
    assert lg.pos_true == [t.pos_ned_m for t in truths]
    assert lg.vel_true == [t.vel_ned_m_s for t in truths]
    assert lg.quat_true == [t.quat_wxyz for t in truths]
    assert lg.omega_true == [t.omega_frd_rad_s for t in truths]
    assert lg.rotor_speed == rotors
    assert lg.speed_cmd == cmds
    assert len(lg.pos_est) == len(lg.quat_est) <= 300
    assert len(lg.controller) == len(lg.thrust_sp) == len(lg.torque_sp) == 300
    for name in ("t_s", "pos_true", "vel_true", "quat_true", "omega_true"):  # the columns as arrays, in one pass
        col = np.array(getattr(lg, name))
        for start in (0, 120):
            arr = lg.truth_array(name, start)
            assert arr.dtype == col.dtype and np.array_equal(arr, col[start:])
    with pytest.raises(ValueError, match="rotor_speed"):
        lg.truth_array("rotor_speed")
    twin = copy.deepcopy(lg)
    pair.step()
    assert len(twin.t_s) == 300 and len(lg.t_s) == 301  # a copy has its own rows


def test_truth_only_log_refuses_the_autopilot_columns() -> None:
    pair = InProcessPair("eth", seed=2, prepare=False, log="truth")
    pair.run_for(0.1)
    assert pair.log is not None and len(pair.log.pos_true) == 25
    with pytest.raises(ValueError, match="ground truth only"):
        _ = pair.log.speed_cmd


def _loss_flight(pair: InProcessPair) -> np.ndarray:
    """Take off to 3 m, lose rotor 1, fly 0.6 s spinning: the truth of every frame."""
    assert pair.arm_and_takeoff(3.0)
    pair.command(420, 101, 1, 1, 0, 0.0)  # MAV_CMD_INJECT_FAILURE: motor 1 off
    pair.run_for(0.6)
    assert pair.ap.controller == "mpc_spin"
    assert pair.log is not None
    return np.array(
        [(*q, *w, *p) for q, w, p in zip(pair.log.quat_true, pair.log.omega_true, pair.log.pos_true, strict=True)]
    )


def test_a_copied_prepared_autopilot_flies_as_a_freshly_prepared_one() -> None:
    params = {"SYS_FAILURE_EN": 1.0, "MIS_TAKEOFF_ALT": 3.0}
    fresh = _loss_flight(InProcessPair("eth", seed=3, params=params))
    first = InProcessPair("eth", seed=3, params=params, reuse_prepared=True)  # prepares, keeps a copy
    again = InProcessPair("eth", seed=3, params=params, reuse_prepared=True)  # a copy of that
    assert again.ap is not first.ap and again.params is again.ap.params
    assert np.array_equal(_loss_flight(first), fresh)
    assert np.array_equal(_loss_flight(again), fresh)


def test_a_mapping_copied_on_use_is_the_deep_copy_of_its_source() -> None:
    shared = [0.5]
    src = {"a": [1.0, shared], "b": [2.0, shared]}
    obj = {"shared": shared, "ready": src}
    memo: dict[int, object] = {}
    memo[id(src)] = lazy = _CopiedOnUse(src, memo)
    new = copy.deepcopy(obj, memo)
    assert new["ready"] is lazy and list(lazy) == ["a", "b"] and len(lazy) == 2 and "a" in lazy
    a = lazy["a"]  # copied now, with the memo of the copy that made the mapping
    assert a == [1.0, [0.5]] and a is not src["a"] and lazy["a"] is a
    assert a[1] is new["shared"] and a[1] is not shared  # references shared as in a one-pass copy
    assert lazy.pop("b") == [2.0, [0.5]] and lazy.pop("b", None) is None and list(lazy) == ["a"]
    lazy["c"] = [3.0]
    with pytest.raises(KeyError):
        _ = lazy["zz"]
    assert copy.deepcopy(lazy) == {"a": [1.0, [0.5]], "c": [3.0]}
    assert src == {"a": [1.0, [0.5]], "b": [2.0, [0.5]]} and src["a"][1] is shared  # the source untouched


def test_copies_whose_failure_controllers_are_copied_on_use_fly_as_deep_copies() -> None:
    # a pair at its (later) onset kept as the start of copies, as the campaign keeps one: copies
    # taking a failure controller when they switch fly as a one-pass deep copy, bit for bit
    params = {"SYS_FAILURE_EN": 1.0, "MIS_TAKEOFF_ALT": 3.0}
    kept = InProcessPair("eth", seed=5, params=params, reuse_prepared=True)
    assert isinstance(kept.ap._spin_ready, _CopiedOnUse)  # the prepared core's copy (itself copied on use)
    assert kept.arm_and_takeoff(3.0)
    n_ready = len(kept.ap._spin_ready)

    def loss(pair: InProcessPair) -> np.ndarray:
        k0 = len(pair.log.t_s) if pair.log else 0
        pair.command(420, 101, 1, 1, 0, 0.0)  # MAV_CMD_INJECT_FAILURE: motor 1 off
        pair.run_for(0.6)
        assert pair.ap.controller == "mpc_spin" and pair.log is not None
        return np.array([(*q, *w, *p) for q, w, p in zip(pair.log.quat_true[k0:], pair.log.omega_true[k0:],
                                                        pair.log.pos_true[k0:], strict=True)])  # fmt: skip

    first = copy_kept(kept, (kept.ap,))
    second = copy_kept(kept, (kept.ap,))
    a = loss(first)
    assert len(first.ap._spin_ready) == n_ready - 1  # the one taken at the switch
    b = loss(second)
    c = loss(copy.deepcopy(kept))
    assert len(a) == 150 and np.array_equal(a, b) and np.array_equal(a, c)


def test_the_tracker_says_from_when_it_takes_estimates() -> None:
    tr = DetectionTracker(8_000_000, (3,), 0.5)
    assert tr.estimates_from_us == 8_300_000
    tr.estimate(8_299_996, (1.0, 1.0, 0.1, 1.0))  # earlier: changes nothing
    assert tr.result().lam_err_03 is None
    tr.estimate(8_300_000, (1.0, 1.0, 0.45, 1.0))
    assert tr.result().lam_err_03 == pytest.approx(-0.05)
    assert DetectionTracker(8_000_000, (), 1.0).estimates_from_us is None


def test_a_fault_scheduled_after_the_start_is_the_configured_fault() -> None:
    v = load_vehicle("eth")
    fault = ScheduledFault(0.402, FailureUnit.SYSTEM_MOTOR, FailureType.WRONG, 2, 0.4)
    wind = WindConfig(gust_std_m_s=0.5)
    ref = Simulator(v, SimConfig(wind=wind, faults=(fault,)), 7)
    sim = Simulator(v, SimConfig(wind=wind), 7)
    for k in range(200):
        if k == 50:
            sim.schedule((fault,))
        for s in (ref, sim):
            s.sensor_frame()
            s.advance(ActuatorCommand(s.time_us, (0.7, 0.6, 0.7, 0.6), True))
        assert np.array_equal(ref.state_array, sim.state_array)
    assert [(e.time_us, e.what) for e in sim.fault_events] == [(e.time_us, e.what) for e in ref.fault_events]
    assert sim.fault_events[0].time_us == 402_000


def _flight(fault: str, rotor: int, lam: float) -> Flight:
    return Flight("t", "eth", fault, rotor, lam, "moving", 5.0, 0.5, 0.0, 6.0, 3.0, 4)


def _same(a: dict[str, object], b: dict[str, object]) -> bool:
    def norm(v: object) -> object:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    skip = set(campaign.TIMING_COLUMNS)
    return {k: norm(v) for k, v in a.items() if k not in skip} == {k: norm(v) for k, v in b.items() if k not in skip}


def test_flights_flown_on_from_a_shared_onset_are_the_flights_flown_whole() -> None:
    partial, none = _flight("partial", 2, 0.5), _flight("none", 0, 1.0)
    assert prefix_key(partial) == prefix_key(none)
    campaign._prefixes.clear()
    shared = [run_flight(partial), run_flight(none)]  # the first flies the frames before the onset, keeps them
    assert prefix_key(partial) in campaign._prefixes
    whole = [run_flight(partial, share_onset=False), run_flight(none, share_onset=False)]  # no copy
    campaign._prefixes.clear()
    assert [r["error"] for r in shared] == ["", ""] and [r["detected"] for r in shared] == [True, False]
    assert _same(shared[0], whole[0]) and _same(shared[1], whole[1])
    # the copy's flight flew only the frames after the onset (5 s): flown_s says so, sim_s does not
    assert shared[0]["flown_s"] == whole[0]["flown_s"] == whole[0]["sim_s"]
    assert shared[1]["sim_s"] == whole[1]["sim_s"]
    assert abs(shared[1]["flown_s"] - (shared[1]["sim_s"] - 5.0)) < 0.01


def test_axis_angle_is_the_per_sample_rotation_loop() -> None:
    from ftc_common.rotation import quat_to_dcm
    from gcs_tools.flight_metrics import axis_angle_deg

    rng = np.random.default_rng(0)
    q = rng.standard_normal((2000, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    q[:5] = (1.0, 0.0, 0.0, 0.0)  # level: the axis -z at 0 deg (the clip at -1)
    for n in ((0.0, 0.0, -1.0), (0.3, -0.2, -0.93)):
        nv = np.asarray(n)
        # the loop it replaced (gcs_tools/flight_metrics.py before issue 15)
        ref = [math.degrees(math.acos(max(-1.0, min(1.0, -float((quat_to_dcm(qk) @ nv)[2]))))) for qk in q]
        assert np.array_equal(axis_angle_deg(q, n), np.array(ref))
