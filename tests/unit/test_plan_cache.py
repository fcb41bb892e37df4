"""The stores of spin-up plans (:mod:`autopilot.plan_cache`): a plan saved is the plan loaded, a
file that cannot be read is refused with a message and counts as missing, the user's store comes
before the shipped plans, and the shipped plans are those the default autopilot prepares."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autopilot.core import Autopilot
from autopilot.ftc.spinup_plan import NX, SpinupPlan
from autopilot.params import ParamStore
from autopilot.plan_cache import PACKAGE_DIR, PACKAGED_VEHICLES, DiskPlanCache
from ftc_common.vehicle import load_vehicle


def _plan(seed: int) -> SpinupPlan:
    rng = np.random.default_rng(seed)
    h = 5
    return SpinupPlan(
        rng.normal(size=(h, 3)), rng.normal(size=(h + 1, NX)), rng.normal(size=(h, 3, NX)), rng.normal(size=h + 1),
        1.5, 7, 0.25, 0.004,
    )  # fmt: skip


def test_a_saved_plan_is_loaded_by_another_store(tmp_path: Path) -> None:
    key = ("eth", (0,), 0.2, (1.0, 2.0))
    a = DiskPlanCache(tmp_path)
    a[key] = _plan(1)
    assert a.saved == 1 and len(list(tmp_path.glob("*.npz"))) == 1
    b = DiskPlanCache(tmp_path)
    got = b.get(key)
    assert got is not None and b.loaded == 1
    p = _plan(1)
    for name in ("forces_n", "states", "gains", "angle_deg"):
        assert np.array_equal(getattr(got, name), getattr(p, name))
    assert (got.cost, got.iterations, got.wall_s, got.dt_s) == (p.cost, p.iterations, p.wall_s, p.dt_s)
    assert b.get(("eth", (1,), 0.2, (1.0, 2.0))) is None  # another key: not there


def test_an_unreadable_file_is_refused_with_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = ("eth", (2,))
    DiskPlanCache(tmp_path)[key] = _plan(2)
    (f,) = tmp_path.glob("*.npz")
    f.write_bytes(b"not a plan")
    assert DiskPlanCache(tmp_path).get(key) is None
    assert "ignored" in capsys.readouterr().err


def test_no_directory_keeps_plans_in_memory_only(tmp_path: Path) -> None:
    c = DiskPlanCache(None)
    c[("k",)] = _plan(3)
    assert c.get(("k",)) is not None and c.saved == 0


def test_the_user_store_comes_before_the_shipped_plans(tmp_path: Path) -> None:
    key = ("eth", (3,))
    shipped, user = tmp_path / "shipped", tmp_path / "user"
    DiskPlanCache(shipped, packaged=None)[key] = _plan(4)
    c = DiskPlanCache(user, packaged=shipped)
    got = c.get(key)
    assert got is not None and (c.loaded, c.loaded_packaged) == (1, 1)
    assert np.array_equal(got.forces_n, _plan(4).forces_n)
    DiskPlanCache(user, packaged=None)[key] = _plan(5)
    c2 = DiskPlanCache(user, packaged=shipped)
    got2 = c2.get(key)
    assert got2 is not None and c2.loaded_packaged == 0 and np.array_equal(got2.forces_n, _plan(5).forces_n)


class _ShippedOnly(DiskPlanCache):
    """The shipped plans only; a plan not there is a failure (nothing is computed)."""

    def get(self, key: tuple[object, ...], default: object = None) -> SpinupPlan:  # type: ignore[override]
        try:
            return self[key]
        except KeyError:
            raise AssertionError(
                "a plan an autopilot with the default parameters prepares is not shipped: the shipped plans "
                "are stale; run `python -m autopilot.plan_cache --package`"
            ) from None


@pytest.mark.parametrize("vehicle", PACKAGED_VEHICLES)
def test_the_shipped_plans_are_those_the_default_autopilot_prepares(vehicle: str) -> None:
    store = _ShippedOnly(None, packaged=PACKAGE_DIR)
    core = Autopilot(load_vehicle(vehicle), ParamStore())
    for _ in core.prepare_spin(store):
        pass
    # every plan asked for was found among the shipped ones (a miss fails in get), none computed
    planned = sum(r.ctrl._prepared is not None for r in core._spin_ready.values())  # controllers flying a plan
    assert store.saved == 0 and store.loaded_packaged == planned
    if vehicle == "eth":
        assert planned == 4  # one per rotor (two rotors lost: no plan is flown)
