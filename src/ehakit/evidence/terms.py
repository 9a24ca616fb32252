"""The paper's statements about its waveforms, as separate soft likelihood terms.

Each :class:`Term` quotes its sentence, names the runs it reads and reduces them to one
scalar statistic per rig (:meth:`Term.value`). The statistic passes when it lies on the
stated side of its ``threshold``; the term's log-likelihood is a soft step,

    ln L = ln sigmoid(margin / width),   margin = (statistic - threshold) · sense

which is ~0 for a statistic comfortably on the passing side, ln ½ at the threshold and
falls linearly (slope 1/width) on the failing side. Ratios are compared in log (a
statistic of 1.1 against a threshold 1 has margin ln 1.1). A run that diverged fails
every term that reads it by :data:`DIVERGED_MARGIN` widths.

The per-run statistics are batch reductions (:func:`baseline_reduction`,
:func:`esmobc_reduction`), computed chunk by chunk in :func:`ehakit.sim.simulate_batch`:

=================  ===========================================================  =======
column             what it is, over the run's evaluation window                 unit
=================  ===========================================================  =======
``reversal_ratio`` max|e| where |x˙1d| < 25 % of its peak (near a reversal)     -
                   over max|e| elsewhere
``harmonic_share`` share of the variance of u in harmonics 1-10 of the          -
                   reference frequency (the window is whole periods)
``lift_ratio``     mean |u| while the reference rises (lifting the load) over    -
                   mean |u| while it falls
``err_xh2`` ...    the ESMO's error ratios (:func:`ehakit.estimation.error_ratios`) -
=================  ===========================================================  =======
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ehakit.estimation import ESTIMATES, EXPLAINS_NOTHING, error_ratios
from ehakit.sim.batch import Window

#: A reference rate below this share of its peak counts as "at a reversal".
REVERSAL_BAND = 0.25
#: Harmonics of the reference frequency that count as "the same frequency" (1..N).
HARMONICS = 10
#: A diverged run fails each term it feeds by this many widths.
DIVERGED_MARGIN = 10.0

Stats = Mapping[str, float]


def stat_key(scenario: str, controller: str, name: str) -> str:
    """The key of one run's statistic in a rig's flat statistics: ``scenario/ctrl/name``."""
    return f"{scenario}/{controller}/{name}"


@dataclass(frozen=True)
class Term:
    """One statement of the paper as a soft likelihood term (module docstring).

    ``value`` maps a rig's statistics (:func:`stat_key` keys) to the term's statistic;
    ``log`` compares it in log; ``sense`` is +1 if it must exceed ``threshold``, -1 if it
    must stay below.
    """

    name: str
    quote: str
    source: str
    meaning: str
    value: Callable[[Stats], float]
    threshold: float
    width: float
    sense: int = 1
    log: bool = True

    def margin(self, stat: float) -> float:
        """Signed distance of ``stat`` past the threshold, in widths (> 0: passes)."""
        if not math.isfinite(stat) or (self.log and stat <= 0):
            return -DIVERGED_MARGIN
        x, t = (math.log(stat), math.log(self.threshold)) if self.log else (stat, self.threshold)
        return self.sense * (x - t) / self.width

    def log_likelihood(self, stat: float) -> float:
        """ln sigmoid(margin): the term's contribution to the log-likelihood."""
        m = self.margin(stat)
        return -math.log1p(math.exp(-m)) if m > -30 else m

    def passes(self, stat: float) -> bool:
        """Is the statement true of this statistic."""
        return self.margin(stat) > 0

    def to_dict(self) -> dict:
        """Plain data for reports (the function is described by ``meaning``)."""
        return {
            "name": self.name,
            "quote": self.quote,
            "source": self.source,
            "meaning": self.meaning,
            "threshold": self.threshold,
            "width": self.width,
            "sense": "above" if self.sense > 0 else "below",
            "log": self.log,
        }


def _run(scenario: str, controller: str, name: str) -> Callable[[Stats], float]:
    key = stat_key(scenario, controller, name)
    return lambda s: s.get(key, math.nan)


def _worse(scenario: str, index: str, than: tuple[str, ...]) -> Callable[[Stats], float]:
    """STW's index over the largest of the others' (> 1: STW is worse than all)."""

    def value(s: Stats) -> float:
        others = [s.get(stat_key(scenario, c, index), math.nan) for c in than]
        return s.get(stat_key(scenario, "stw", index), math.nan) / max(others)

    return value


def _better(scenario: str, index: str, than: tuple[str, ...]) -> Callable[[Stats], float]:
    """The smallest of the others' index over STW's (> 1: STW is better than all)."""

    def value(s: Stats) -> float:
        others = [s.get(stat_key(scenario, c, index), math.nan) for c in than]
        return min(others) / s.get(stat_key(scenario, "stw", index), math.nan)

    return value


REVERSALS = (
    "the tracking errors significantly increase when the actuator changes the motion "
    "direction due to the friction between the vanes of the actuator and its frame and the "
    "load force applied to the actuator shaft"
)
TABLE2_STW = (
    "compared to PID and PIDVFF controllers, although both the maximal tracking error and "
    "standard deviation performance indexes are higher, the average tracking error obtained "
    "by the STW controller is significantly smaller"
)
TABLE4_STW = (
    "the STW controller exhibited the worst tracking performance in all three performance indexes"
)
SMOOTH = "a relatively smooth control input was obtained by using the ESMOBC"
PERIODIC = (
    "a periodical control input signal was constructed with the same frequency as the "
    "reference trajectory"
)
LIFTING = (
    "Due to the influence of the gravitational load, a higher control effort has to be "
    "generated when lifting the load, and vice versa"
)
ESTIMATES_FOLLOW = (
    "The estimated values of the angular speed of the actuator's shaft, load "
    "pressure-related term, and lumped disturbance in the pressure dynamics are illustrated "
    "in Figure 8, Figure 9 and Figure 10 ... it is able to estimate not only immeasurable "
    "system states but also disturbance"
)
_PAIR = ("pid", "pidvff")
_ESTIMATE_WORDS = {"xh2": "shaft speed (Fig. 8)", "xh3": "load-pressure term (Fig. 9)",
                   "xhe": "lumped disturbance (Fig. 10)"}  # fmt: skip


def _terms() -> tuple[Term, ...]:
    out = [
        Term(
            f"reversal-peaks-{c}",
            REVERSALS,
            "§4.2.1, Fig. 5",
            f"slow-light {c.upper()}: max|e| near reversals over max|e| elsewhere > 1",
            _run("slow-light", c, "reversal_ratio"),
            1.0,
            0.1,
        )
        for c in ("pid", "pidvff", "stw")
    ]
    out += [
        Term(
            "table2-stw-Me-higher",
            TABLE2_STW,
            "§4.2.1, Table 2",
            "slow-light: STW's Me over the larger of PID's and PIDVFF's > 1",
            _worse("slow-light", "Me", _PAIR),
            1.0,
            0.1,
        ),
        Term(
            "table2-stw-sigma-higher",
            TABLE2_STW,
            "§4.2.1, Table 2",
            "slow-light: STW's σe over the larger of PID's and PIDVFF's > 1",
            _worse("slow-light", "sigma", _PAIR),
            1.0,
            0.1,
        ),
        Term(
            "table2-stw-mu-smaller",
            TABLE2_STW,
            "§4.2.1, Table 2",
            "slow-light: the smaller of PID's and PIDVFF's μe over STW's > 1",
            _better("slow-light", "mu", _PAIR),
            1.0,
            0.1,
        ),
    ]
    out += [
        Term(
            f"table4-stw-worst-{index}",
            TABLE4_STW,
            "§4.2.3, Table 4",
            f"fast-light: STW's {index} over the larger of PID's and PIDVFF's > 1 (ESMOBC's "
            "cells are held out)",
            _worse("fast-light", index, _PAIR),
            1.0,
            0.1,
        )
        for index in ("Me", "mu", "sigma")
    ]
    out += [
        Term(
            "fig11-off-the-limit",
            SMOOTH,
            "§4.2.3, Fig. 11",
            "fast-light ESMOBC: share of the window at the pump limit < 5 % (the report's "
            "warning level)",
            _run("fast-light", "esmobc", "sat_frac"),
            0.05,
            0.02,
            sense=-1,
            log=False,
        ),
        Term(
            "fig11-periodic",
            PERIODIC,
            "§4.2.3, Fig. 11",
            f"fast-light ESMOBC: share of u's variance in harmonics 1-{HARMONICS} of the "
            "reference frequency > 0.8",
            _run("fast-light", "esmobc", "harmonic_share"),
            0.8,
            0.05,
            log=False,
        ),
        Term(
            "fig11-lifting",
            LIFTING,
            "§4.2.3, Fig. 11",
            "fast-light ESMOBC: mean |u| while the reference rises over mean |u| while it "
            "falls > 1",
            _run("fast-light", "esmobc", "lift_ratio"),
            1.0,
            0.05,
        ),
    ]
    out += [
        Term(
            f"fig{8 + i}-estimate-{name}",
            ESTIMATES_FOLLOW,
            f"§4.2.3, Fig. {8 + i}",
            f"fast-light ESMOBC: error ratio of the {_ESTIMATE_WORDS[name]} estimate < "
            f"{EXPLAINS_NOTHING} (ehakit.estimation)",
            _run("fast-light", "esmobc", f"err_{name}"),
            EXPLAINS_NOTHING,
            0.1,
            sense=-1,
            log=False,
        )
        for i, name in enumerate(ESTIMATES)
    ]
    return tuple(out)


#: Every qualitative term, in the order of the paper.
TERMS: tuple[Term, ...] = _terms()


def _rates(window: Window) -> np.ndarray:
    """The reference rate x˙1d [rad/s] at every sample of the window, one row per run."""
    t = window.times()
    out = np.empty_like(t)
    for j, run in enumerate(window.runs):
        out[j] = run.scenario.reference(t[j])[1]
    return out


def reversal_ratio(e1: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """max|e1| near reversals (|rate| < REVERSAL_BAND · max|rate|) over max|e1| elsewhere,
    along the last axis."""
    a = np.abs(e1)
    near = np.abs(rate) < REVERSAL_BAND * np.abs(rate).max(axis=-1, keepdims=True)
    inside = np.where(near, a, 0.0).max(axis=-1)
    outside = np.where(near, 0.0, a).max(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(outside > 0, inside / np.where(outside > 0, outside, 1.0), np.inf)


def harmonic_share(u: np.ndarray, cycles: np.ndarray) -> np.ndarray:
    """Share of the variance of ``u`` (rows of whole reference periods, ``cycles`` of them)
    in the reference's harmonics 1..:data:`HARMONICS`."""
    x = u - u.mean(axis=-1, keepdims=True)
    power = np.abs(np.fft.rfft(x, axis=-1)) ** 2
    power[..., 0] = 0.0
    total = power.sum(axis=-1)
    share = np.zeros(u.shape[0])
    for j in range(u.shape[0]):
        bins = np.rint(cycles[j] * np.arange(1, HARMONICS + 1)).astype(int)
        bins = bins[(bins > 0) & (bins < power.shape[-1])]
        share[j] = power[j, bins].sum() / total[j] if total[j] > 0 else 1.0
    return share


def lift_ratio(u: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """mean |u| while the reference rises over mean |u| while it falls, along the last axis."""
    a = np.abs(u)
    up, down = rate > 0, rate < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(up, a, 0.0).sum(-1) / up.sum(-1)
        fall = np.where(down, a, 0.0).sum(-1) / down.sum(-1)
        return np.where(fall > 0, rise / np.where(fall > 0, fall, 1.0), np.inf)


def baseline_reduction(window: Window) -> dict[str, np.ndarray]:
    """Per-run statistics of light (e1, u, u_drive) windows: ``reversal_ratio``."""
    return {"reversal_ratio": reversal_ratio(window.columns["e1"], _rates(window))}


def esmobc_reduction(window: Window) -> dict[str, np.ndarray]:
    """Per-run statistics of full logs: ``harmonic_share``, ``lift_ratio``, ``err_xh2`` ...

    The statistics are taken over each run's evaluation window (whole periods).
    """
    cols = window.columns
    n = cols["u"].shape[0]
    out = {name: np.full(n, np.nan) for name in ("harmonic_share", "lift_ratio")}
    out.update({f"err_{e}": np.full(n, np.nan) for e in ESTIMATES})
    rate_all = _rates(window)
    for j, run in enumerate(window.runs):
        if not window.finished[j]:
            continue
        ts = window.sample_time
        start = run.scenario.eval_start(ts)
        u = cols["u"][j : j + 1, start:]
        rate = rate_all[j : j + 1, start:]
        cycles = np.array([u.shape[1] * ts / run.scenario.reference.period])
        out["harmonic_share"][j] = harmonic_share(u, cycles)[0]
        out["lift_ratio"][j] = lift_ratio(u, rate)[0]
        log = {k: v[j] for k, v in cols.items()}
        ratios = error_ratios(log, run.controller.model, ts, start=start)
        for e in ESTIMATES:
            out[f"err_{e}"][j] = float(ratios[e])
    return out


def text_log_likelihood(stats: Stats, terms: tuple[Term, ...] = TERMS) -> tuple[float, dict]:
    """Sum of the terms' log-likelihoods, and each term's statistic."""
    values = {t.name: float(t.value(stats)) for t in terms}
    total = sum(t.log_likelihood(values[t.name]) for t in terms)
    return float(total), values


__all__ = [
    "HARMONICS",
    "REVERSAL_BAND",
    "TERMS",
    "Term",
    "baseline_reduction",
    "esmobc_reduction",
    "harmonic_share",
    "lift_ratio",
    "reversal_ratio",
    "stat_key",
    "text_log_likelihood",
]
