"""numba for the core's per-sample kernels of one URDF arm, with plain Python as the fallback.

A kernel is a plain Python function of arrays and floats written as explicit loops (the
arithmetic of a few core methods on 6-vectors, where numpy would spend about 1 µs of fixed
cost per call on each of a dozen products and sums). :class:`Kernels` compiles a set of them
by numba on first use (``cache=True``: a process after the first loads them from
``__pycache__``), or hands back the plain functions when numba cannot be imported or
``TELEOP_NDOB_JIT=0``. numba does not contract ``a * b + c`` into an FMA without
``fastmath``, and nothing is reordered, so the compiled kernels give the very bits of the
plain ones (``test_urdf_stacked``, ``test_urdf_kernels``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

Kernel = Callable[..., Any]


def jit_enabled() -> bool:
    """False with ``TELEOP_NDOB_JIT=0`` (the plain-Python kernels run)."""
    return os.environ.get('TELEOP_NDOB_JIT', '1') != '0'


class Kernels:
    """The compiled form of ``entry`` (the kernels called from Python) with ``helpers``
    (functions the entries call, inlined when compiled); :attr:`plain` is the same as plain
    Python. :meth:`get` compiles on the first call; tests may set :attr:`active`."""

    def __init__(self, entry: Sequence[Kernel], helpers: Sequence[Kernel] = ()) -> None:
        self.plain: tuple[Kernel, ...] = tuple(entry)
        self.helpers = tuple(helpers)
        self.active: tuple[Kernel, ...] | None = None

    def get(self) -> tuple[Kernel, ...]:
        """The kernels to call: compiled, or :attr:`plain` without numba."""
        if self.active is None:
            self.active = self._compile() if jit_enabled() else self.plain
        return self.active

    def _compile(self) -> tuple[Kernel, ...]:
        try:
            import numba
            from numba.extending import register_jitable
        except ImportError:  # pragma: no cover - numba is a dependency
            return self.plain
        for fn in self.helpers:
            register_jitable(fn)
        jit = numba.njit(cache=True, nogil=True)
        return tuple(jit(fn) for fn in self.plain)
