"""Python's cyclic garbage collector run between frames, never inside one.

CPython starts a collection when enough container objects have been allocated, i.e. inside
whatever code allocates next: for a flight loop, in the middle of a frame's computation. A
generation-1 pass measured 2.5 ms of CPU and a generation-2 pass far more (they grow with what the
process holds), so a frame that happened to trigger one overran its 4 ms budget with no work of
its own. Flight software does such housekeeping in the idle time between control cycles; so does
this: :meth:`GcPacer.start` (before the first frame) collects everything, freezes what exists then
(the prepared controllers and plans live as long as the process, see :func:`gc.freeze`) and turns
the automatic collector off; :meth:`GcPacer.idle`, called by the loop after a frame's answer has
gone out, applies CPython's own generational policy (the same thresholds, :func:`gc.get_threshold`)
there. Memory is reclaimed as before (reference counting is untouched; cycles at most a few
frames later).

This is the process edge's business (the loop calls it); the pure cores know nothing of it.
"""

from __future__ import annotations

import gc


class GcPacer:
    """Runs the collector's passes at a point the caller chooses (between frames)."""

    def __init__(self) -> None:
        th = gc.get_threshold()
        self.threshold0 = max(1, int(th[0]))
        self.threshold1 = max(1, int(th[1]))
        self.threshold2 = max(1, int(th[2]))
        self.passes = [0, 0, 0]  # collections run, per generation
        self.active = False

    def start(self) -> None:
        """Collect and freeze what exists now, then turn the automatic collector off."""
        gc.collect()
        gc.freeze()
        gc.disable()
        self.active = True

    def stop(self) -> None:
        """Turn the automatic collector back on (e.g. at exit)."""
        if self.active:
            gc.enable()
            self.active = False

    def idle(self) -> int:
        """Between frames: run the pass CPython would have run by now, if any; returns the
        generation collected (-1: none). As CPython does: nothing until generation 0 holds more
        than ``threshold0`` new objects, then the oldest generation whose count is over its
        threshold (generation 2's extra condition in CPython, a quarter of the long-lived objects
        pending, is dropped: what lives long is frozen)."""
        if not self.active:
            return -1
        c0, c1, c2 = gc.get_count()
        if c0 <= self.threshold0:
            return -1
        gen = 2 if c2 > self.threshold2 else 1 if c1 > self.threshold1 else 0
        gc.collect(gen)
        self.passes[gen] += 1
        return gen
