"""Issue 16 items 3 and 6 with the real client: MAVSDK's Offboard plugin (the native MAVSDK
binding, ``pip install mavsdk`` >= 4: the C++ core in-process, no mavsdk_server) on the API
link, a pymavlink ground station on the GCS link, the real processes over UDP (a clocked pair;
MAVSDK streams its set points at 20 Hz of wall time on its own thread, so the set points arrive at
simulated times that depend on the wall clock: the bounds below have margins for that).

One flight: OFFBOARD refused without a set point stream; MAVSDK starts it after streaming;
a 4 m square in position mode (each corner within 0.3 m), a 1 m/s velocity segment; a NaN set
point refused while the vehicle keeps flying; a complete rotor loss in OFFBOARD (the fault-tolerant
controller takes over, the GCS is told); then MAVSDK goes away and the offboard-loss failsafe
(COM_OF_LOSS_T, COM_OBL_RC_ACT 0: Position mode) takes over."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.offboard.offboard import Offboard, OffboardResult, PositionNedYaw, VelocityNedYaw  # noqa: E402

from gcs_tools.scripted import Gcs, sitl_pair  # noqa: E402

pytestmark = pytest.mark.integration
NAN = math.nan
ALT_M = 5.0


def truth_after(gcs: Gcs, t_s: float) -> np.ndarray:
    ts = np.asarray(gcs.truth.t_s)
    return np.asarray(gcs.truth.pos, dtype=float)[ts >= t_s]


def texts_since(gcs: Gcs, n: int) -> list[str]:
    return [t for _, _, t in gcs.texts[n:]]


def test_mavsdk_offboard_square_velocity_nan_complete_loss_and_loss_failsafe(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=2, clocked=True) as pair:
        gcs = pair.gcs
        gcs.request_truth(50.0)
        assert gcs.set_param("SYS_FAILURE_EN", 1, int32=True) == 1
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpin://0.0.0.0:{pair.api_port}")
            system = None
            for _ in range(300):  # discovery needs the autopilot's heartbeats: let the clock run
                gcs.wait_sim(0.1)
                system = sdk.first_autopilot(0.05)
                if system is not None:
                    break
            assert system is not None, "MAVSDK did not discover the autopilot"
            gcs.takeoff_to(ALT_M)

            n = len(gcs.texts)
            assert gcs.command(176, 1, 6, 0) == 1  # DO_SET_MODE OFFBOARD, no stream: TEMPORARILY_REJECTED
            assert gcs.mode() == "LOITER"
            gcs.wait_sim(0.2)
            assert any("Switching to Offboard is currently not available" in t for t in texts_since(gcs, n))

            # MAVSDK streams its set points on the wall clock (20 Hz) and the vehicle judges the stream
            # in simulated time (> 2 Hz for 1 s to enter, COM_OF_LOSS_T to keep it): at the pair's
            # full speed (about 10x) that is 2 Hz, too few; at most 2 simulated s per wall s, 10 Hz
            gcs.pace = 2.0
            ob = Offboard(system)
            ob.set_position_ned(PositionNedYaw(0.0, 0.0, -ALT_M, 0.0))
            gcs.wait_sim(1.5)  # > 2 Hz for more than 1 s
            assert ob.start() == OffboardResult.SUCCESS
            gcs.wait(lambda: gcs.mode() == "OFFBOARD", 10.0, "mode OFFBOARD")

            for north, east in ((4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (0.0, 0.0)):
                ob.set_position_ned(PositionNedYaw(north, east, -ALT_M, 0.0))
                gcs.wait_sim(8.0)
                got = np.asarray(gcs.truth.pos[-1])
                err = float(np.linalg.norm(got - (north, east, -ALT_M)))
                print(f"corner ({north}, {east}): truth {np.round(got, 3)}, error {err:.3f} m")
                assert err < 0.3

            ob.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
            t0 = gcs.sim_time_s
            gcs.wait_sim(4.0)
            ts = np.asarray(gcs.truth.t_s)
            vel = np.asarray(gcs.truth.vel, dtype=float)[ts >= t0 + 2.0]
            print(f"velocity segment: mean truth velocity {np.round(vel.mean(axis=0), 3)} over its last 2 s")
            assert vel[:, 0].mean() == pytest.approx(1.0, abs=0.1) and abs(vel[:, 1].mean()) < 0.1
            hold = (float(gcs.truth.pos[-1][0]), 0.0, -ALT_M)
            ob.set_position_ned(PositionNedYaw(hold[0], hold[1], hold[2], 0.0))
            gcs.wait_sim(5.0)

            # a NaN where a value is required: refused, said, and the vehicle flies on
            n = len(gcs.texts)
            before = np.asarray(gcs.truth.pos[-1])
            gcs.conn.mav.set_position_target_local_ned_send(
                0, 1, 1, 1, 0xDF8, NAN, 0.0, -ALT_M, 0, 0, 0, 0, 0, 0, 0.0, 0.0
            )
            gcs.wait_sim(1.0)
            assert any(t.startswith("Offboard set point refused: x is nan") for t in texts_since(gcs, n))
            assert gcs.mode() == "OFFBOARD"
            assert float(np.linalg.norm(np.asarray(gcs.truth.pos[-1]) - before)) < 0.2

            # a complete loss of rotor 1 in OFFBOARD: the FTC flies MAVSDK's set point, the GCS is told
            n = len(gcs.texts)
            t_fault = gcs.sim_time_s
            assert gcs.command(420, 101, 1, 1) == 0
            gcs.wait_sim(6.0)
            said = texts_since(gcs, n)
            print(said)
            assert any(t.startswith("Motor 1 failure detected") for t in said)  # (texts come in 50-char chunks)
            assert any(t.startswith("FTC: motor 1 lost, MPC spin") for t in said)
            assert int(gcs.last["HEARTBEAT"].system_status) == 6  # MAV_STATE_EMERGENCY
            assert gcs.mode() == "OFFBOARD"  # COM_ACT_FAIL_ACT 0: keep flying
            after = truth_after(gcs, t_fault)
            drift = float(np.abs(after[:, :2] - hold[:2]).max())
            print(f"after the loss: lowest {-after[:, 2].max():.2f} m, drift {drift:.2f} m")
            assert after[:, 2].max() < -ALT_M + 1.5  # no more than 1.5 m lost, no crash
        finally:
            sdk.destroy()  # MAVSDK gone: its stream stops

        n = len(gcs.texts)
        gcs.wait(lambda: gcs.mode() == "POSCTL", 30.0, "the offboard-loss failsafe")
        assert "Failsafe: offboard lost, POSCTL" in texts_since(gcs, n)
        gcs.release_clock()
