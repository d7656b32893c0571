"""Small linear-algebra helpers, in array form and in *component form*.

Array form: matrices ``(..., n, n)``, vectors ``(..., n)``, as the public core API takes them.

Component form is how the core evaluates its equations: a vector is a tuple of its ``n``
components and a matrix a tuple of rows of components, where each component is either a
Python ``float`` (one arm) or an array of the batch shape (a batch of arms, e.g. ``(B,)``).
Every formula is written once, elementwise, on components; the same line of code then runs
on floats (no per-call numpy overhead, which dominates 2-vector arithmetic) and on batch
arrays (vectorised over the batch). Both paths execute the same IEEE operations in the same
order, so a batch member equals its single run bit for bit, and no result depends on which
BLAS kernel the machine picks for a 2x2 product.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np

from .errors import ShapeError
from .validation import FloatArray

#: One component: a ``float`` for one arm or an array of the batch shape for a batch.
Component = Any
#: A vector in component form: ``n`` components.
Vec = tuple[Component, ...]
#: A matrix in component form: ``n`` rows of ``n`` components.
Mat = tuple[tuple[Component, ...], ...]


def fn(x: Component, y: Component = 0.0) -> ModuleType:
    """``math`` if the components are floats, else ``numpy``: the module whose ``sin``/``cos``
    to call. For float64 both return the same bits (checked in ``test_batch``)."""
    return math if isinstance(x, float) and isinstance(y, float) else np


def split(x: FloatArray) -> Vec:
    """Array ``(..., n)`` -> component form: floats for ``(n,)``, views ``(...)`` otherwise."""
    if x.ndim == 1:
        return tuple(x.tolist())
    return tuple(x[..., i] for i in range(x.shape[-1]))


def join(v: Vec) -> FloatArray:
    """Component form -> array ``(..., n)``; float and array components broadcast."""
    if all(isinstance(c, float) for c in v):
        return np.array(v, dtype=float)
    return np.stack(np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in v)), axis=-1)


def split_mat(A: FloatArray) -> Mat:
    """Array ``(..., n, n)`` -> component form (rows of components)."""
    if A.ndim == 2:
        return tuple(tuple(row) for row in A.tolist())
    rows, cols = A.shape[-2:]
    return tuple(tuple(A[..., i, j] for j in range(cols)) for i in range(rows))


def join_mat(A: Mat) -> FloatArray:
    """Component form -> array ``(..., n, n)``; float and array components broadcast."""
    if all(isinstance(c, float) for row in A for c in row):
        return np.array(A, dtype=float)
    shape = np.broadcast_shapes(*(np.shape(c) for row in A for c in row))
    out = np.empty(shape + (len(A), len(A[0])))
    for i, row in enumerate(A):
        for j, c in enumerate(row):
            out[..., i, j] = c
    return out


def _components(a: Any) -> Any:
    # An argument of an array-form method: vectors to components; scalars (a time, a
    # period) and None pass through.
    if a is None or isinstance(a, (int, float, np.generic)):
        return a
    return split(np.asarray(a, dtype=float))


def array_form(component: Callable[..., Any], *, returns: str = 'vec') -> Callable[..., Any]:
    """The array-form method of a component-form method ``<name>_c``, so that each equation
    is written once (as ``<name>_c``) and the array API is only the conversion around it.

    Vector arguments (arrays or sequences, ``(..., n)``) are split into components, scalars
    and None pass through; the result is joined back (``returns='vec'``: ``(..., n)``,
    ``'mat'``: ``(..., n, n)``, ``'none'``: no result).
    """
    to_array = {'vec': join, 'mat': join_mat, 'none': None}[returns]

    def method(self: Any, *args: Any, **kwargs: Any) -> Any:
        out = component(self, *[_components(a) for a in args],
                        **{k: _components(v) for k, v in kwargs.items()})
        return out if to_array is None else to_array(out)

    method.__name__ = component.__name__.removesuffix('_c')
    method.__qualname__ = component.__qualname__.removesuffix('_c')
    method.__doc__ = (component.__doc__ or '') + '\n\n(Array form: arrays in, arrays out.)'
    method.__wrapped__ = component  # type: ignore[attr-defined]  # for inspect.signature
    return method


@functools.cache
def _unrolled(rows: int, cols: int, transpose: bool) -> Any:
    # ``A v`` (or ``Aᵀ v``) for an ``rows x cols`` matrix as one expression per output,
    # ``Σ_j`` summed left to right (j = 0, 1, …), ~3x faster than a Python loop. Generated
    # from the two integers only, once per shape.
    k = rows if transpose else cols
    vs = ', '.join(f'v{j}' for j in range(k))
    if transpose:
        outs = ', '.join(' + '.join(f'A[{j}][{i}] * v{j}' for j in range(rows))
                         for i in range(cols))
        body = f'({outs},)'
    else:
        body = 'tuple([' + ' + '.join(f'r[{j}] * v{j}' for j in range(cols)) + ' for r in A])'
    scope: dict[str, Any] = {}
    exec(f'def f(A, v):\n    {vs}, = v\n    return {body}\n', scope)
    return scope['f']


# The 2x2 branches below are the generated product inlined (the same operations in the same
# order): this arithmetic runs tens of times per loop step of the paper's arm, where one more
# call costs as much as the arithmetic itself.
def matvec_c(A: Mat, v: Vec) -> Vec:
    """``A v`` in component form: ``Σ_j A_ij v_j``, summed in the order j = 0, 1, …"""
    if len(v) == 2 and len(A) == 2:
        (a00, a01), (a10, a11) = A
        v0, v1 = v
        return (a00 * v0 + a01 * v1, a10 * v0 + a11 * v1)
    if len(A[0]) != len(v):
        raise ShapeError(f'matvec: a {len(A)}x{len(A[0])} matrix times {len(v)} components')
    return _unrolled(len(A), len(v), False)(A, v)  # type: ignore[no-any-return]


def rmatvec_c(A: Mat, v: Vec) -> Vec:
    """``Aᵀ v`` in component form: ``Σ_j A_ji v_j``, summed in the order j = 0, 1, …"""
    if len(v) == 2 and len(A[0]) == 2:
        (a00, a01), (a10, a11) = A
        v0, v1 = v
        return (a00 * v0 + a10 * v1, a01 * v0 + a11 * v1)
    if len(A) != len(v):
        raise ShapeError(f'rmatvec: the transpose of a {len(A)}x{len(A[0])} matrix times '
                         f'{len(v)} components')
    return _unrolled(len(A), len(A[0]), True)(A, v)  # type: ignore[no-any-return]


def solve2_c(M: Mat, r: Vec) -> Vec:
    """``M⁻¹ r`` for a 2x2 ``M`` in component form, by Cramer's rule (closed form)."""
    (m00, m01), (m10, m11) = M
    r0, r1 = r
    det = m00 * m11 - m01 * m10
    return ((m11 * r0 - m01 * r1) / det, (m00 * r1 - m10 * r0) / det)


def add_c(a: Vec, b: Vec) -> Vec:
    """``a + b`` componentwise."""
    if len(a) == 2:
        return (a[0] + b[0], a[1] + b[1])
    return tuple([x + y for x, y in zip(a, b)])


def sub_c(a: Vec, b: Vec) -> Vec:
    """``a - b`` componentwise."""
    if len(a) == 2:
        return (a[0] - b[0], a[1] - b[1])
    return tuple([x - y for x, y in zip(a, b)])


def clip_c(v: Vec, limit: Vec) -> Vec:
    """``clip(v, -limit, limit)`` componentwise (NaN stays NaN, as with ``np.clip``)."""
    if len(v) == 2:
        (x0, x1), (l0, l1) = v, limit
        if (isinstance(x0, float) and isinstance(x1, float) and isinstance(l0, float)
                and isinstance(l1, float)):
            return (min(max(x0, -l0), l0), min(max(x1, -l1), l1))
    elif type(v[0]) is float and type(limit[0]) is float:
        # one n-joint arm: min(max(x, -lim), lim) as comparisons (NaN fails both: stays NaN)
        try:
            return tuple([lim if x > lim else (-lim if x < -lim else x)
                          for x, lim in zip(v, limit)])
        except ValueError:  # array components among the floats (a batch): below
            pass
    out = []
    for x, lim in zip(v, limit):
        if isinstance(x, float) and isinstance(lim, float):
            out.append(min(max(x, -lim), lim))
        else:
            out.append(np.clip(x, -lim, lim))
    return tuple(out)


def matvec(A: FloatArray, v: FloatArray) -> FloatArray:
    """``A v`` for a matrix ``(n, n)`` or a batch ``(..., n, n)`` and vectors ``(..., n)``."""
    return join(matvec_c(split_mat(np.asarray(A, dtype=float)), _components(v)))
