"""Records the process edge builds without their frozen ``__init__`` (a cost per frame): each is
the same record the constructor gives, every field set."""

from __future__ import annotations

import dataclasses

from autopilot.interfaces import VehicleSnapshot
from autopilot.sim_link import imu_from_values
from ftc_common.messages import ImuFrame
from gcs_tools.inprocess import InProcessPair


def _rebuilt(rec: object) -> object:
    cls = type(rec)
    return cls(**{f.name: getattr(rec, f.name) for f in dataclasses.fields(cls)})  # type: ignore[arg-type]


def test_snapshot_is_the_constructors_record() -> None:
    pair = InProcessPair("eth", seed=1, log=False)
    snaps = [pair.ap.snapshot()]  # before the first frame (no state, no home)
    assert pair.arm_and_takeoff(2.0)
    pair.run_for(0.5)
    snaps.append(pair.ap.snapshot())
    for snap in snaps:
        assert type(snap) is VehicleSnapshot
        assert list(vars(snap)) == [f.name for f in dataclasses.fields(VehicleSnapshot)]
        assert snap == _rebuilt(snap)
        assert snap.extra is not pair.ap.extra  # a copy: later frames do not change it
    assert snaps[1].armed and snaps[1].home_valid and not snaps[0].home_valid


def test_imu_from_values_is_the_constructors_record() -> None:
    v = (123_456, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.2, 0.0, 0.4, 1013.25, 0.0, 12.5, 21.0, 7167, 0)
    imu = imu_from_values(v)
    assert type(imu) is ImuFrame
    assert list(vars(imu)) == [f.name for f in dataclasses.fields(ImuFrame)]
    assert imu == ImuFrame(123_456, (0.1, -0.2, -9.8), (0.01, 0.02, -0.03), (0.2, 0.0, 0.4), 1013.25, 12.5, 21.0, 7167)
