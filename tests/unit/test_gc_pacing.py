"""The garbage collector's passes between frames (:mod:`ftc_common.gc_pacing`): off while the
pacer runs, a pass when CPython's thresholds say so, cycles reclaimed, on again after stop."""

from __future__ import annotations

import gc
import weakref

from ftc_common.gc_pacing import GcPacer


class _Node:
    def __init__(self) -> None:
        self.other: _Node | None = None


def test_the_pacer_collects_cycles_between_frames_only() -> None:
    was_enabled = gc.isenabled()
    pacer = GcPacer()
    try:
        pacer.start()
        assert not gc.isenabled()
        a, b = _Node(), _Node()
        a.other, b.other = b, a
        ref = weakref.ref(a)
        del a, b
        # below the generation-0 threshold: nothing runs, the cycle is still there
        assert pacer.idle() == -1 and ref() is not None
        junk = [[] for _ in range(pacer.threshold0 + 1)]  # young containers over the threshold
        gens = [pacer.idle()]
        assert gens[0] in (0, 1, 2) and ref() is None  # the pass reclaimed the cycle
        assert sum(pacer.passes) == 1
        del junk
        # generation 1 after threshold1 generation-0 passes, as CPython does
        kept = []
        for _ in range(2 * (pacer.threshold1 + 1)):
            kept.append([[] for _ in range(pacer.threshold0 + 1)])  # survivors: each allocation counts
            gens.append(pacer.idle())
        assert 1 in gens or 2 in gens
    finally:
        pacer.stop()
        gc.unfreeze()
        if was_enabled:
            gc.enable()
    assert gc.isenabled() == was_enabled


def test_an_idle_pacer_does_nothing() -> None:
    pacer = GcPacer()
    assert pacer.idle() == -1 and pacer.passes == [0, 0, 0]
