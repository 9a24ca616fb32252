"""Distributions of an uncertain parameter, as inverse CDFs of a unit draw.

Every distribution maps a draw ``u`` in [0, 1) to a value with :meth:`Distribution.ppf`,
so one code path serves independent random draws and Latin hypercube designs alike. A
distribution may be relative to the parameter's *nominal* value (the value in the rig,
scenario or controller before sampling): ``uniform`` with ``percent = 20`` spans
nominal x (1 ± 0.2), and ``normal`` / ``lognormal`` centre on the nominal unless given a
``mean`` / ``median``. Values are in the parameter's own unit (SI, or the unit its
declaration states, e.g. degrees for ``scenario.reference.amplitude_deg``).

TOML forms (inside ``[parameters]``)::

    "plant.beta" = { dist = "uniform", percent = 20 }
    "scenario.load_mass" = { dist = "uniform", low = 1.0, high = 21.0 }
    "plant.Af" = { dist = "normal", std = 1.2 }                  # mean: nominal
    "plant.air_fraction" = { dist = "lognormal", median = 2e-3, sigma = 0.5 }
    "sensor.counts_per_rev" = { dist = "choice", values = [4096, 20000], weights = [1, 3] }
    "sensor.noise_std" = 1e-4                                   # same as dist = "fixed"
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.special import ndtr, ndtri

from ehakit.params.spec import ParameterError

DEFAULT_TRUNCATE = 4.0


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"{what} must be finite, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Distribution:
    """Base: a value as a function of a unit draw ``u`` and the nominal value."""

    kind: ClassVar[str] = ""
    #: Whether the distribution consumes a random dimension (False for ``fixed``).
    random: ClassVar[bool] = True

    def ppf(self, u: np.ndarray, nominal: float) -> np.ndarray:
        """Values for draws ``u`` in [0, 1), in the parameter's unit."""
        raise NotImplementedError

    def support(self, nominal: float) -> tuple[float, ...]:
        """The values to validate against the parameter's range: the extremes (or all)."""
        raise NotImplementedError

    def to_dict(self) -> dict:
        """Plain-data form, with ``dist`` first (as in the TOML)."""
        out = {"dist": self.kind}
        out.update({k: v for k, v in self.__dict__.items() if v is not None})
        return out


@dataclass(frozen=True)
class Fixed(Distribution):
    """Always ``value``."""

    kind: ClassVar[str] = "fixed"
    random: ClassVar[bool] = False
    value: float = 0.0

    def ppf(self, u: np.ndarray, nominal: float) -> np.ndarray:
        return np.full(np.shape(u), self.value, dtype=float)

    def support(self, nominal: float) -> tuple[float, ...]:
        return (self.value,)


@dataclass(frozen=True)
class Uniform(Distribution):
    """Uniform on [low, high], or on nominal x (1 ± percent/100)."""

    kind: ClassVar[str] = "uniform"
    low: float | None = None
    high: float | None = None
    percent: float | None = None

    def bounds(self, nominal: float) -> tuple[float, float]:
        """[low, high] for this nominal value."""
        if self.percent is None:
            return float(self.low), float(self.high)
        a = nominal * (1 - self.percent / 100)
        b = nominal * (1 + self.percent / 100)
        return min(a, b), max(a, b)

    def ppf(self, u: np.ndarray, nominal: float) -> np.ndarray:
        lo, hi = self.bounds(nominal)
        return lo + np.asarray(u, dtype=float) * (hi - lo)

    def support(self, nominal: float) -> tuple[float, ...]:
        return self.bounds(nominal)


def _truncated_normal_ppf(u, mean, std, lo, hi):
    a = ndtr((lo - mean) / std)
    b = ndtr((hi - mean) / std)
    p = a + np.asarray(u, dtype=float) * (b - a)
    return np.clip(mean + std * ndtri(p), lo, hi)


def _within(lo: float, hi: float, low: float | None, high: float | None) -> tuple[float, float]:
    """The truncation interval [lo, hi], cut further to the optional ``low`` / ``high``."""
    return (lo if low is None else max(lo, low), hi if high is None else min(hi, high))


@dataclass(frozen=True)
class Normal(Distribution):
    """Normal with ``mean`` (default: nominal) and ``std`` (or ``percent`` of the mean),
    truncated to mean ± ``truncate`` std and to optional ``low`` / ``high``."""

    kind: ClassVar[str] = "normal"
    mean: float | None = None
    std: float | None = None
    percent: float | None = None
    truncate: float = DEFAULT_TRUNCATE
    low: float | None = None
    high: float | None = None

    def moments(self, nominal: float) -> tuple[float, float]:
        """(mean, std) for this nominal value."""
        mean = nominal if self.mean is None else self.mean
        std = self.std if self.std is not None else abs(mean) * self.percent / 100
        return mean, std

    def bounds(self, nominal: float) -> tuple[float, float]:
        """Truncation interval [lo, hi]."""
        mean, std = self.moments(nominal)
        return _within(mean - self.truncate * std, mean + self.truncate * std, self.low, self.high)

    def ppf(self, u: np.ndarray, nominal: float) -> np.ndarray:
        mean, std = self.moments(nominal)
        lo, hi = self.bounds(nominal)
        if std == 0:
            return np.full(np.shape(u), mean, dtype=float)
        return _truncated_normal_ppf(u, mean, std, lo, hi)

    def support(self, nominal: float) -> tuple[float, ...]:
        return self.bounds(nominal)


@dataclass(frozen=True)
class LogNormal(Distribution):
    """ln(value) normal around ln(``median``) (default: nominal) with std ``sigma``,
    truncated to ± ``truncate`` sigma and to optional ``low`` / ``high``."""

    kind: ClassVar[str] = "lognormal"
    median: float | None = None
    sigma: float | None = None
    truncate: float = DEFAULT_TRUNCATE
    low: float | None = None
    high: float | None = None

    def bounds(self, nominal: float) -> tuple[float, float]:
        """Truncation interval [lo, hi] in the parameter's unit."""
        med = nominal if self.median is None else self.median
        lo = med * math.exp(-self.truncate * self.sigma)
        hi = med * math.exp(self.truncate * self.sigma)
        return _within(lo, hi, self.low, self.high)

    def ppf(self, u: np.ndarray, nominal: float) -> np.ndarray:
        med = nominal if self.median is None else self.median
        lo, hi = self.bounds(nominal)
        if self.sigma == 0:
            return np.full(np.shape(u), med, dtype=float)
        z = _truncated_normal_ppf(u, math.log(med), self.sigma, math.log(lo), math.log(hi))
        return np.clip(np.exp(z), lo, hi)

    def support(self, nominal: float) -> tuple[float, ...]:
        return self.bounds(nominal)


@dataclass(frozen=True)
class Choice(Distribution):
    """One of ``values`` with probabilities proportional to ``weights`` (default equal)."""

    kind: ClassVar[str] = "choice"
    values: tuple[float, ...] = ()
    weights: tuple[float, ...] | None = None

    def ppf(self, u: np.ndarray, nominal: float) -> np.ndarray:
        w = np.ones(len(self.values)) if self.weights is None else np.asarray(self.weights)
        edges = np.cumsum(w) / w.sum()
        idx = np.searchsorted(edges, np.asarray(u, dtype=float), side="right")
        return np.asarray(self.values, dtype=float)[np.minimum(idx, len(self.values) - 1)]

    def support(self, nominal: float) -> tuple[float, ...]:
        return tuple(self.values)

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"dist": self.kind, "values": list(self.values)}
        if self.weights is not None:
            out["weights"] = list(self.weights)
        return out


KINDS: dict[str, type[Distribution]] = {
    c.kind: c for c in (Fixed, Uniform, Normal, LogNormal, Choice)
}
_FIELDS = {
    "fixed": {"value"},
    "uniform": {"low", "high", "percent"},
    "normal": {"mean", "std", "percent", "truncate", "low", "high"},
    "lognormal": {"median", "sigma", "truncate", "low", "high"},
    "choice": {"values", "weights"},
}


def parse_distribution(data: Any, where: str) -> Distribution:
    """Build a distribution from its TOML form; ``where`` prefixes every error message.

    A bare number is a :class:`Fixed` value. Impossible distributions (low > high, a
    negative std, non-positive weights, ...) raise :class:`ParameterError`.
    """
    if not isinstance(data, dict):
        return Fixed(_number(data, f"{where} (a fixed value)"))
    data = dict(data)
    kind = data.pop("dist", None)
    if kind is None:
        raise ParameterError(
            f"{where}: missing dist = ...; one of {', '.join(KINDS)} (or a bare number)"
        )
    if kind not in KINDS:
        raise ParameterError(f"{where}: unknown dist = {kind!r}; known: {', '.join(KINDS)}")
    unknown = sorted(set(data) - _FIELDS[kind])
    if unknown:
        raise ParameterError(
            f"{where}: unknown key {unknown[0]!r} for dist = {kind!r}; "
            f"known: {', '.join(sorted(_FIELDS[kind]))}"
        )
    if kind == "choice":
        return _parse_choice(data, where)
    num = {k: _number(v, f"{where}: {k}") for k, v in data.items()}
    if kind == "fixed":
        if "value" not in num:
            raise ParameterError(f"{where}: dist = 'fixed' needs value = ...")
        return Fixed(num["value"])
    if kind == "uniform":
        return _parse_uniform(num, where)
    for key in ("truncate", "std", "sigma"):
        if key in num and num[key] < 0:
            raise ParameterError(f"{where}: {key} = {num[key]:g} must not be negative")
    if "truncate" in num and num["truncate"] == 0:
        raise ParameterError(f"{where}: truncate must be positive (in standard deviations)")
    if "low" in num and "high" in num and num["low"] >= num["high"]:
        raise ParameterError(f"{where}: low = {num['low']:g} must be below high = {num['high']:g}")
    if kind == "normal":
        if ("std" in num) == ("percent" in num):
            raise ParameterError(f"{where}: dist = 'normal' needs exactly one of std, percent")
        if "percent" in num and num["percent"] <= 0:
            raise ParameterError(f"{where}: percent = {num['percent']:g} must be positive")
        return Normal(**num)
    if "sigma" not in num:
        raise ParameterError(f"{where}: dist = 'lognormal' needs sigma = ... (std of ln value)")
    if "median" in num and num["median"] <= 0:
        raise ParameterError(f"{where}: median = {num['median']:g} must be positive")
    for key in ("low", "high"):
        if key in num and num[key] <= 0:
            raise ParameterError(f"{where}: {key} = {num[key]:g} must be positive for lognormal")
    return LogNormal(**num)


def _parse_uniform(num: dict[str, float], where: str) -> Uniform:
    has_range = "low" in num or "high" in num
    if has_range == ("percent" in num):
        raise ParameterError(f"{where}: dist = 'uniform' needs either low and high, or percent")
    if "percent" in num:
        if num["percent"] <= 0:
            raise ParameterError(f"{where}: percent = {num['percent']:g} must be positive")
        return Uniform(percent=num["percent"])
    if "low" not in num or "high" not in num:
        raise ParameterError(f"{where}: dist = 'uniform' needs both low and high")
    if num["low"] >= num["high"]:
        raise ParameterError(f"{where}: low = {num['low']:g} must be below high = {num['high']:g}")
    return Uniform(low=num["low"], high=num["high"])


def _parse_choice(data: dict, where: str) -> Choice:
    values = data.get("values")
    if not isinstance(values, list) or not values:
        raise ParameterError(f"{where}: dist = 'choice' needs a non-empty list values = [...]")
    vals = tuple(_number(v, f"{where}: values[{i}]") for i, v in enumerate(values))
    weights = data.get("weights")
    if weights is None:
        return Choice(values=vals)
    if not isinstance(weights, list) or len(weights) != len(vals):
        raise ParameterError(
            f"{where}: weights must be a list as long as values ({len(vals)} entries)"
        )
    w = tuple(_number(x, f"{where}: weights[{i}]") for i, x in enumerate(weights))
    if any(x < 0 for x in w) or sum(w) <= 0:
        raise ParameterError(f"{where}: weights must be non-negative with a positive sum")
    return Choice(values=vals, weights=w)
