"""Task distributions of Table 2: laws for the magnitude ``D`` and the 2-D task vector ``(D cos t, D sin t)``.

Every distribution is a small immutable, picklable object that samples with a ``numpy.random.Generator``,
gives its log-density and says whether a point lies in its support.
"""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "MAX_TASK_NORM",
    "Distribution",
    "Exponential",
    "MagnitudeLaw",
    "TaskDistribution",
    "Uniform",
    "check_distribution",
    "check_draws",
    "check_tasks",
    "describe",
    "draw_tasks",
    "real_array",
]

TWO_PI = 2.0 * math.pi
# Angles recomputed with ``arctan2`` from sampled points may miss ``[0, theta_max]`` by a rounding error.
_ANGLE_TOLERANCE = 1e-9
#: Largest task norm an env accepts (world units: metres in the MuJoCo families). The Table 2 tasks are below 1.1;
#: the bound keeps every observation and reward finite, e.g. DenseAntNav's ``-||xy - s_T||`` within its
#: ``reward_bounds`` of ``-2e6`` (its observed ``xy`` are clipped to ``1e6``) and far inside float32.
MAX_TASK_NORM = 1e5
#: Longest ``repr`` an error message quotes.
_REPR_LIMIT = 120


def describe(value: Any) -> str:
    """``repr(value)`` for an error message, cut to a readable length (the ``repr`` of an int of more than 4300
    digits, or of an object with a broken ``__repr__``, raises: then its type, and an int's size in bits)."""
    try:
        text = repr(value)
    except Exception:
        text = f"an int of {value.bit_length()} bits" if isinstance(value, int) else f"a {type(value).__name__}"
    return text if len(text) <= _REPR_LIMIT else f"{text[: _REPR_LIMIT - 3]}..."


def real_array(value: Any, name: str, requirement: str) -> np.ndarray:
    """``value`` as a float64 array if it holds real numbers only: ints or floats, any shape, NaN and inf included.

    Bools, complex numbers, strings, ``None``, ragged nests and ints beyond float64 are refused: a ``ValueError``
    that reads ``f"{name} must {requirement}: ..."`` (e.g. ``requirement="be a finite array of shape (2,)"``).
    """
    error = f"{name} must {requirement}: real numbers only (ints or floats; no bools, complex, strings or None)"
    try:
        x = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as e:
        raise ValueError(f"{error}, got {describe(value)}") from e
    if x.dtype == object:  # Python ints beyond int64, or mixed objects: each must be a real number
        if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in x.flat):
            raise ValueError(f"{error}, got {describe(value)}")
        try:
            return x.astype(np.float64)
        except OverflowError as e:
            error = f"{name} must {requirement}: ints within float64 (below 1.8e308)"
            raise ValueError(f"{error}, got {describe(value)}") from e
    if x.dtype.kind not in "iuf":
        raise ValueError(f"{error}, got dtype {x.dtype}: {describe(value)}")
    return x.astype(np.float64)


def check_tasks(
    value: Any, n: int | None, name: str, requirement: str | None = None, at_most: float = MAX_TASK_NORM
) -> np.ndarray:
    """``value`` as finite float64 tasks of shape ``(n, 2)`` (``(2,)`` when ``n`` is ``None``), each of norm at
    most ``at_most``, else a ``ValueError`` that reads ``f"{name} must {requirement}, got ..."``."""
    shape = (2,) if n is None else (n, 2)
    if requirement is None:
        requirement = f"be a finite array of shape {shape} with norms at most {at_most:g}"
    x = real_array(value, name, requirement)
    if x.shape != shape:
        raise ValueError(f"{name} must {requirement}, got shape {x.shape}: {describe(value)}")
    with np.errstate(over="ignore"):
        inside = np.all(np.abs(x) <= at_most) and np.all(np.hypot(x[..., 0], x[..., 1]) <= at_most)
    if not inside:  # NaN compares False: refused too
        raise ValueError(f"{name} must {requirement}, got {describe(value)}")
    return x


def _valid_tasks(value: Any, shape: tuple[int, ...], at_most: float) -> bool:
    """Whether ``value`` is already a float64 array of ``shape`` whose tasks are finite with norms <= ``at_most``."""
    if not (isinstance(value, np.ndarray) and value.dtype == np.float64 and value.shape == shape):
        return False
    with np.errstate(over="ignore"):
        return bool(np.all(np.abs(value) <= at_most) and np.all(np.hypot(value[..., 0], value[..., 1]) <= at_most))


def draw_tasks(
    distribution: Distribution, rng: np.random.Generator, n: int, name: str = "task_distribution"
) -> np.ndarray:
    """``distribution.sample(rng, n)``, checked: finite float64 tasks ``(n, 2)`` of norm at most
    :data:`MAX_TASK_NORM`, else a ``ValueError`` naming ``name`` and the distribution's type."""
    return _checked_draw(distribution, distribution.sample(rng, n), n, name)


def check_draws(distribution: Distribution, draws: list[Any], name: str = "task_distribution") -> np.ndarray:
    """Draws of one task each (``distribution.sample(rng_i, 1)``, one per copy) checked together, as
    :func:`draw_tasks` checks one draw: the ``(len(draws), 2)`` tasks. One numpy check for the batch, not one per
    copy: a vector env's autoresets draw a task per copy that restarts."""
    if all(isinstance(d, np.ndarray) and d.dtype == np.float64 and d.shape == (1, 2) for d in draws):
        batch = np.concatenate(draws) if draws else np.zeros((0, 2))
        if _valid_tasks(batch, batch.shape, MAX_TASK_NORM):
            return batch
    return np.concatenate([_checked_draw(distribution, d, 1, name) for d in draws])


def _checked_draw(distribution: Distribution, tasks: Any, n: int, name: str) -> np.ndarray:
    return check_tasks(
        tasks,
        n,
        f"{name} ({type(distribution).__name__})",
        f"return finite tasks of shape (n, 2) with norms at most {MAX_TASK_NORM:g} from sample(rng, n); for n={n}",
    )


def _real(name: str, value: Any, allowed: str) -> float:
    """``value`` as a float, or a ``ValueError`` naming ``name`` and what is ``allowed``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number ({allowed}), got {describe(value)}")
    try:
        value = float(value)
    except OverflowError as e:
        raise ValueError(f"{name} must be finite ({allowed}), got {describe(value)}") from e
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite ({allowed}), got {value!r}")
    return value


def _check_rng(rng: Any) -> None:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")


def _check_n(n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    return int(n)


class MagnitudeLaw(ABC):
    """A law on ``D >= 0``: the magnitude of a task vector."""

    @abstractmethod
    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` magnitudes, shape ``(n,)``, float64."""

    @abstractmethod
    def log_prob(self, d: np.ndarray) -> np.ndarray:
        """Log-density of magnitudes ``d`` (any shape); ``-inf`` outside the support."""

    @abstractmethod
    def cdf(self, d: np.ndarray) -> np.ndarray:
        """Cumulative distribution function at ``d`` (any shape)."""

    @abstractmethod
    def contains(self, d: np.ndarray) -> np.ndarray:
        """Whether each magnitude lies in the support (boolean, same shape as ``d``)."""


@dataclass(frozen=True)
class Uniform(MagnitudeLaw):
    """``D ~ U(lo, hi)`` with ``0 <= lo < hi``: density ``1 / (hi - lo)`` on ``[lo, hi]``."""

    lo: float
    hi: float

    def __post_init__(self) -> None:
        lo = _real("lo", self.lo, "0 <= lo < hi")
        hi = _real("hi", self.hi, "0 <= lo < hi")
        if lo < 0:
            raise ValueError(f"lo must be >= 0 (a magnitude is non-negative), got lo={lo}")
        if not lo < hi:
            raise ValueError(f"lo must be < hi, got lo={lo}, hi={hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        _check_rng(rng)
        return rng.uniform(self.lo, self.hi, _check_n(n))

    def log_prob(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64)
        return np.where(self.contains(d), -math.log(self.hi - self.lo), -np.inf)

    def cdf(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64)
        return np.clip((d - self.lo) / (self.hi - self.lo), 0.0, 1.0)

    def contains(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64)
        return (d >= self.lo) & (d <= self.hi)

    def __str__(self) -> str:
        return f"U({self.lo:g}, {self.hi:g})"


@dataclass(frozen=True)
class Exponential(MagnitudeLaw):
    """``D ~ Exp(rate)``: density ``rate * exp(-rate * D)`` on ``D >= 0``, untruncated (Table 2)."""

    rate: float

    def __post_init__(self) -> None:
        rate = _real("rate", self.rate, "rate > 0")
        if rate <= 0:
            raise ValueError(f"rate must be > 0, got rate={rate}")
        object.__setattr__(self, "rate", rate)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        _check_rng(rng)
        return rng.exponential(1.0 / self.rate, _check_n(n))

    def log_prob(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64)
        inside = self.contains(d)
        return np.where(inside, math.log(self.rate) - self.rate * np.where(inside, d, 0.0), -np.inf)

    def cdf(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64)
        return np.where(d >= 0, -np.expm1(-self.rate * np.maximum(d, 0.0)), 0.0)

    def contains(self, d: np.ndarray) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64)
        return np.isfinite(d) & (d >= 0)

    def __str__(self) -> str:
        return f"Exp({self.rate:g})"


class Distribution(ABC):
    """A distribution over 2-D task vectors (a target ``s_T`` or a wind ``w_T``).

    Subclass it to pass your own law as ``task_distribution=``; the env only calls :meth:`sample`.
    """

    @abstractmethod
    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` task vectors, shape ``(n, 2)``, float64."""

    @abstractmethod
    def log_prob(self, x: np.ndarray) -> np.ndarray:
        """Log-density (w.r.t. Lebesgue measure on the plane) of tasks ``x``, shape ``(..., 2)`` -> ``(...)``."""

    @abstractmethod
    def contains(self, x: np.ndarray) -> np.ndarray:
        """Whether each task ``x`` of shape ``(..., 2)`` lies in the support, shape ``(...)``."""


@dataclass(frozen=True)
class TaskDistribution(Distribution):
    """The task vector ``(D cos t, D sin t)`` with ``D ~ magnitude`` and ``t ~ U(0, theta_max)`` (Table 2).

    Its density on the plane is ``p_D(r) / (theta_max * r)`` for ``r = ||x||`` and the angle of ``x`` in
    ``[0, theta_max]`` (the Jacobian of polar coordinates); at ``r = 0`` it is ``+inf`` when ``p_D(0) > 0``.

    Example:
        >>> import numpy as np
        >>> from shiftbench import TaskDistribution, Uniform
        >>> p_train = TaskDistribution(Uniform(0.0, 0.5))
        >>> tasks = p_train.sample(np.random.default_rng(0), 3)
        >>> tasks.shape, bool(p_train.contains(tasks).all())
        ((3, 2), True)
    """

    magnitude: MagnitudeLaw
    theta_max: float = TWO_PI

    def __post_init__(self) -> None:
        if not isinstance(self.magnitude, MagnitudeLaw):
            raise ValueError(
                f"magnitude must be a MagnitudeLaw (Uniform(lo, hi) or Exponential(rate)), got {self.magnitude!r}"
            )
        theta_max = _real("theta_max", self.theta_max, "0 < theta_max <= 2*pi")
        if not 0.0 < theta_max <= TWO_PI:
            raise ValueError(f"theta_max must satisfy 0 < theta_max <= 2*pi, got theta_max={theta_max}")
        object.__setattr__(self, "theta_max", theta_max)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        _check_rng(rng)
        n = _check_n(n)
        d = self.magnitude.sample(rng, n)
        theta = rng.uniform(0.0, self.theta_max, n)
        return np.stack([d * np.cos(theta), d * np.sin(theta)], axis=-1)

    def polar(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(r, theta)`` of tasks ``x`` of shape ``(..., 2)``, with ``theta`` in ``[0, 2 pi)``."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1:] != (2,):
            raise ValueError(f"x must have shape (..., 2), got {x.shape}")
        r = np.hypot(x[..., 0], x[..., 1])
        theta = np.arctan2(x[..., 1], x[..., 0])
        theta = np.where(theta < -_ANGLE_TOLERANCE, theta + TWO_PI, np.maximum(theta, 0.0))
        return r, theta

    def _angle_inside(self, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
        full_circle = self.theta_max >= TWO_PI
        return full_circle | (r == 0) | (theta <= self.theta_max + _ANGLE_TOLERANCE)

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        r, theta = self.polar(x)
        with np.errstate(divide="ignore", invalid="ignore"):
            log_p = self.magnitude.log_prob(r) - math.log(self.theta_max) - np.log(r)
        return np.where(self._angle_inside(theta, r), np.nan_to_num(log_p, nan=-np.inf), -np.inf)

    def contains(self, x: np.ndarray) -> np.ndarray:
        r, theta = self.polar(x)
        return self.magnitude.contains(r) & self._angle_inside(theta, r)

    def __str__(self) -> str:
        angle = "2pi" if self.theta_max == TWO_PI else f"{self.theta_max:.4g}"
        if math.isclose(self.theta_max, math.pi / 2):
            angle = "pi/2"
        return f"D~{self.magnitude}, t~U(0, {angle})"


def check_distribution(value: Any, name: str = "task_distribution") -> Distribution:
    """``value`` if it behaves as a :class:`Distribution`: probed with ``n = 1`` and ``n = 2``, its ``sample`` gives
    finite ``(n, 2)`` tasks of norm at most :data:`MAX_TASK_NORM`. A probe sees a few draws only: the envs check
    every task they draw too (:func:`draw_tasks`).

    Raises:
        ValueError: naming ``name`` when ``value`` is not a distribution or a probe fails.
    """
    if not isinstance(value, Distribution):
        raise ValueError(
            f"{name} must be a shiftbench.Distribution (for example TaskDistribution(Uniform(0, 0.5))), "
            f"got {type(value).__name__}: {describe(value)}"
        )
    for n in (1, 2):
        draw_tasks(value, np.random.default_rng(0), n, name)
    return value
