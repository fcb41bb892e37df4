"""Calling a numba kernel's compiled specialisation directly, without the dispatcher.

A call through a numba dispatcher first resolves the argument types (a type fingerprint per
argument, then the lookup of the specialisation): about 0.1 us per argument on this machine, 3
of the ~5 us a call of the spinning controller's 31-argument frame kernel costs. The frame's
hot kernels are called with arguments of the same types every frame (the callers' own buffers
and scalars made float/bool/int at the call), so the specialisation is looked up once
(:func:`entry`) and called directly afterwards.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba


def entry(kernel: Any, *args: object) -> Callable[..., Any]:
    """The compiled specialisation of the numba dispatcher ``kernel`` for the types of ``args``
    (:func:`numba.typeof` of each), as ``kernel.compile`` gives it: the one already in the
    process (the warm-up compiled or loaded it), else loaded from numba's cache or compiled now.
    ``kernel`` is not called. Called directly, it skips the dispatcher's per-call type
    resolution; the caller must pass arguments of the same types again (arrays of the same
    dtype, dimensions and layout; scalars of the same kind)."""
    sig = tuple(numba.typeof(a) for a in args)
    fn: Callable[..., Any] = kernel.compile(sig)
    return fn
