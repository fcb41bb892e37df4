"""Frame-by-frame flight traces for bit-identity checks across a code change (the benches'
``--trace-out`` / ``--trace-in``): named arrays stored in one ``.npz`` and compared record by
record."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def save_trace(path: str | Path, trace: dict[str, np.ndarray]) -> None:
    """Store ``trace`` (record name -> array) in ``path`` (``.npz``)."""
    np.savez(path, **trace)  # type: ignore[arg-type]


def load_trace(path: str | Path) -> dict[str, np.ndarray]:
    """A trace stored by :func:`save_trace`."""
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def compare_traces(new: dict[str, np.ndarray], base: dict[str, np.ndarray]) -> bool:
    """Print the largest difference per record (texts: identical or not); True when every
    record of both traces is identical (NaN equal to NaN)."""
    same = True
    for k in sorted(set(new) | set(base)):
        if k not in new or k not in base:
            print(f"  {k:<34} only in {'the stored run' if k in base else 'this run'}")
            same = False
            continue
        a, b = new[k], base[k]
        if a.shape != b.shape:
            print(f"  {k:<34} shapes differ: {a.shape} vs {b.shape}")
            same = False
            continue
        if a.dtype.kind in "US":
            eq = bool(np.array_equal(a, b))
            print(f"  {k:<34} {'identical' if eq else 'differs'} ({len(a)} texts)")
        else:
            eq = bool(np.array_equal(a, b, equal_nan=True))
            d = float(np.nanmax(np.abs(a - b))) if a.size else 0.0
            print(f"  {k:<34} largest difference {d:.3g} ({'identical' if eq else 'differs'})")
        same = same and eq
    return same
