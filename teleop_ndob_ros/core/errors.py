"""Errors of the numerical core. Each message names the bad value and what was expected."""

from __future__ import annotations


class CoreError(ValueError):
    """Base class of every error the numerical core raises."""


class ShapeError(CoreError):
    """An array has the wrong shape."""


class NotFiniteError(CoreError):
    """An array holds NaN or +-Inf where finite numbers are required."""


class NotHurwitzError(CoreError):
    """A gain makes the error dynamics unstable: a matrix that must be Hurwitz is not."""


class SamplingError(CoreError):
    """A gain places a pole too fast for the sample rate: the sampled loop is not held stable
    (:data:`~teleop_ndob_ros.core.validation.MAX_POLE_TIMES_PERIOD`)."""


class DivergenceError(CoreError):
    """A simulated state left its configured envelope or went non-finite."""


class OutOfRangeError(CoreError):
    """A scalar setting is outside the range the computation supports."""
