"""The simulator's frame path (issue 14): the pieces it computes in its kernels or with fewer
Python calls do what the plain formulas they replaced did, bit for bit, and the workspace views
survive a copy. The references live here, as the plain Python they replaced."""

from __future__ import annotations

import copy
import math
import os
from dataclasses import FrozenInstanceError, replace

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.messages import ActuatorCommand, GroundTruth, ImuFrame  # noqa: E402
from ftc_common.vehicle import load_vehicle  # noqa: E402
from sim import server as srv_mod  # noqa: E402
from sim.battery import Battery  # noqa: E402
from sim.config import BatteryConfig, SimConfig, WindConfig  # noqa: E402
from sim.sensors import GeoReference  # noqa: E402
from sim.server import SimServer  # noqa: E402
from sim.simulator import Simulator  # noqa: E402

finite = st.floats(min_value=-1e12, max_value=1e12, allow_nan=False)


def _clamp_int(x: float, lo: int, hi: int) -> int:
    """The one range-generic rounding the three field conversions replaced."""
    if x != x:
        return 0
    i = int(x + 0.5) if x >= 0 else -int(0.5 - x)
    return lo if i < lo else hi if i > hi else i


@given(st.one_of(finite, st.just(math.nan), st.sampled_from([0.5, -0.5, 1.5, -2.5, 32767.5, -32768.5, 65534.4])))
def test_mavlink_field_conversions_round_half_away_and_clamp(x: float) -> None:
    assert srv_mod._i32(x) == _clamp_int(x, -2147483648, 2147483647)
    assert srv_mod._i16(x) == _clamp_int(x, -32768, 32767)
    assert srv_mod._u16(x) == _clamp_int(x, 0, 65534)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(min_value=0.0, max_value=5000.0),
    st.floats(min_value=0.0, max_value=2e9),
    st.floats(min_value=1e-4, max_value=1.0),
)
def test_battery_step_is_the_python_formula(consumed_mah: float, w3: float, dt_s: float) -> None:
    cfg = BatteryConfig()
    cap, cells, k = 2200.0, 3, 1.7e-7
    b = Battery(cap, cells, k, cfg)
    b._b[0] = consumed_mah
    b.update(np.array([w3 ** (1.0 / 3.0), 0.0, 0.0, 0.0]), dt_s)
    w3_sum = math.pow(abs(w3 ** (1.0 / 3.0)), 3.0)
    # the Python battery model this replaced (sim/battery.py before issue 14)
    soc = max(0.0, 1.0 - consumed_mah / cap)
    ocv = cells * (cfg.cell_empty_v + (cfg.cell_full_v - cfg.cell_empty_v) * soc)
    current = (k * w3_sum / cfg.efficiency + cfg.avionics_w) / ocv
    voltage = max(0.0, ocv - cells * cfg.cell_resistance_ohm * current)
    consumed = consumed_mah + current * dt_s / 3.6
    assert (b.current_a, b.voltage_v, b.consumed_mah) == (current, voltage, consumed)


@settings(deadline=None)
@given(finite, finite, finite)
def test_geodetic_position_is_the_math_degrees_formula(n: float, e: float, d: float) -> None:
    g = GeoReference(47.397742, 8.545594, 488.0)
    lat0 = math.radians(47.397742)
    s = math.sin(lat0)
    den = 1.0 - 6.69437999014e-3 * s * s
    r_m = 6378137.0 * (1.0 - 6.69437999014e-3) / den**1.5
    r_n = 6378137.0 / math.sqrt(den)
    ref = (47.397742 + math.degrees(n / r_m), 8.545594 + math.degrees(e / (r_n * math.cos(lat0))), 488.0 - d)
    assert g.to_geodetic(n, e, d) == ref


def test_the_frame_records_hold_the_values_and_replace_works() -> None:
    sim = Simulator(load_vehicle("eth"), SimConfig(), 1)
    f = sim.sensor_frame()
    assert f.imu == ImuFrame(*f.imu_values) and f.truth == GroundTruth(*f.truth_values)
    assert f.time_us == f.imu.time_us == f.truth.time_us == 0
    assert f.truth.pos_ned_m == (0.0, 0.0, 0.0) and f.truth.alt_msl_m == sim.config.home_alt_msl_m
    assert replace(f, esc=None).esc is None and sim.sensor_frame() is f


def test_a_copied_simulator_flies_on_its_own_workspace() -> None:
    """The workspace views (controls, gust draws, gust, battery) are bound to the copy's own
    workspace: the copy flies exactly as the original and leaves the original untouched."""
    v = load_vehicle("eth")
    sim = Simulator(v, SimConfig(wind=WindConfig(gust_std_m_s=0.5)), 7)
    cmd = ActuatorCommand(0, (0.6,) * 4, True)
    for _ in range(50):
        sim.sensor_frame()
        sim.advance(cmd)
    twin = copy.deepcopy(sim)
    x0, bat0 = sim.state_array, sim.battery.consumed_mah
    for _ in range(100):
        twin.sensor_frame()
        twin.advance(cmd)
    assert np.array_equal(sim.state_array, x0) and sim.battery.consumed_mah == bat0  # untouched
    assert twin.battery.consumed_mah > bat0 and twin.time_us == sim.time_us + 100 * 4000
    for _ in range(100):
        sim.sensor_frame()
        sim.advance(cmd)
    assert np.array_equal(sim.state_array, twin.state_array)
    assert sim.battery.consumed_mah == twin.battery.consumed_mah
    assert np.array_equal(sim.wind.gust_ned_m_s, twin.wind.gust_ned_m_s)
    assert sim.sensor_frame() == twin.sensor_frame()


def test_the_fast_receive_path_gives_what_the_parser_gives() -> None:
    """A datagram of one HIL_ACTUATOR_CONTROLS is taken as the command, with the counters the
    general path keeps; a corrupted one still goes to pymavlink and is counted as bad."""
    sim = Simulator(load_vehicle("eth"), SimConfig(), 1)
    server = SimServer(sim, 0, speed=0.0, host="127.0.0.1")
    try:
        ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        pkt = bytes(ap.hil_actuator_controls_encode(0, [0.25, 0.5, 0.75, 1.0] + [0.0] * 12, 129, 1).pack(ap))
        addr = ("127.0.0.1", 40001)
        server.peer = addr
        server._awaited_us = 0
        server._receive(pkt, addr)
        assert server._cmd == ActuatorCommand(0, (0.25, 0.5, 0.75, 1.0), True)
        # the record made without the frozen __init__ is the same record: equal, same hash, frozen
        assert hash(server._cmd) == hash(ActuatorCommand(0, (0.25, 0.5, 0.75, 1.0), True))
        assert repr(server._cmd) == repr(ActuatorCommand(0, (0.25, 0.5, 0.75, 1.0), True))
        with pytest.raises(FrozenInstanceError):
            server._cmd.armed = False  # type: ignore[misc]
        assert server.mav.total_packets_received == 1 and server.mav.total_bytes_received == len(pkt)
        bad = pkt[:-1] + bytes([pkt[-1] ^ 0xFF])
        server._cmd = None
        server._receive(bad, addr)
        assert server._cmd is None and server.stats.bad_packets == 1
    finally:
        server.close()
