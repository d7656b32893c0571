"""One BLAS thread for the core's small matrices (threadpoolctl).

Every matrix the core multiplies, exponentiates or factors is small: n ≤ 7 joints, a batch
of 2×2 gains. No BLAS call here gains from a worker thread, but OpenBLAS's idle workers
spin for a while after each call they joined (about 0.1 s here), burning the CPU of another
core. The offline loop's setup makes such calls (``expm`` and ``eig`` of the gains), so each
run started with a worker spinning beside it: the UR5 loop (``measure_offline_urdf(3.0)``,
3,000 steps, CPU per step best of 3, two pairs alternated, quiet) took 88.1 / 87.8 µs per
step of process CPU with the default two threads against 52.5 / 52.5 µs with one, and its
overhead ratio was 4.17 / 4.18 against 2.45 / 2.48.

:func:`one_blas_thread` limits every loaded BLAS to one thread for a block (threadpoolctl's
``threadpool_limits``, restored after). It imports ``scipy.linalg`` first, which loads
scipy's own OpenBLAS (a second library beside numpy's): a limit covers only the libraries
loaded when it is set. The ``teleop-ndob`` command sets ``OPENBLAS_NUM_THREADS=1`` before
numpy loads (unless it is set), which covers every library of its process; node processes
get it from the runner (``graph/processes.py``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar('F', bound=Callable[..., Any])


def one_blas_thread() -> Any:
    """A context manager: every loaded BLAS (numpy's and scipy's) at one thread inside."""
    import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS, so the limit covers it)
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api='blas')


def with_one_blas_thread(fn: F) -> F:
    """``fn`` run inside :func:`one_blas_thread`."""
    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        with one_blas_thread():
            return fn(*args, **kwargs)
    return wrapped  # type: ignore[return-value]
