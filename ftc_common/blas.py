"""One BLAS/LAPACK thread for the flight's linear algebra.

numpy and scipy call OpenBLAS, which by default starts a thread per core and splits each call
among them. The flight's matrices are small (the MPC's 10 x 10 to 60 x 60, 3-vectors), so the
threads only cost their hand-offs, and on a busy machine the hand-off waits for a core: a
scipy.linalg.expm of a 10 x 10 matrix measured 18.8 ms with the default threads at load 9 on this
2-core machine and 45 us with one. The processes of the pair (and the in-process pair) therefore
run BLAS on one thread, set at their start with threadpoolctl (which reaches the library already
loaded, whatever the environment said).
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits


def one_blas_thread() -> None:
    """Limit BLAS (OpenBLAS, MKL, ...) to one thread in this process, from now on."""
    threadpool_limits(limits=1, user_api="blas")
