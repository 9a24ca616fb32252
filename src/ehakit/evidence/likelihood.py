"""The likelihood of a rig under the paper's evidence: the baseline cells and the text.

**Tables.** The 27 baseline cells (PID, PIDVFF, STW × Me, μe, σe × Tables 2-4) in log
ratio, each ``ln(sim/paper) ~ N(0, s²)`` independently, with one model-error scale ``s``
for all of them. ``s`` is inferred: its prior is log-uniform on
[:data:`SCALE_LO`, :data:`SCALE_HI`] and it is integrated out exactly,

    L_tables(J) = ∫ p(s) (2π s²)^(-n/2) exp(-J / 2s²) ds,   J = Σ ln(sim/paper)²

(an incomplete gamma function of J), so the sampler need not carry it. Its conditional
posterior given J is recorded per sample (``scale`` = the mode sqrt(J/(n+1))). **ESMOBC's
nine cells are never read here**: they are the held-out prediction.

**Text.** The qualitative terms of :mod:`ehakit.evidence.terms`, summed.

**Evidence** ``tables`` uses the first, ``text`` the second, ``both`` their sum. Every
evaluation computes both (and records both), so any posterior can be checked against the
other evidence without simulating again.

One evaluation of a set of rigs is two :func:`~ehakit.sim.simulate_batch` calls: the nine
baseline runs of every rig (no logs; the reversal statistic is a batch reduction) and
ESMOBC's fast-light run of every rig (full logs, reduced to its statistics chunk by chunk,
then dropped). Runs already simulated for an identical rig, controller, reading and scenario
come from a cache, so a move that changes one reading re-runs only that controller.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammainc, gammaln

from ehakit.calibration.objective import log_ratio
from ehakit.calibration.targets import BASELINES, INDEX_COLUMNS, Cell, baseline_cells
from ehakit.control import make_controller
from ehakit.control.base import GAIN_UNITS
from ehakit.evidence.prior import BASE, Prior
from ehakit.evidence.terms import (
    TERMS,
    Term,
    baseline_reduction,
    esmobc_reduction,
    stat_key,
)
from ehakit.params.presets import load_rig
from ehakit.params.spec import ParameterError
from ehakit.scenario import Scenario, load_scenario
from ehakit.sim.batch import RunSpec, simulate_batch

#: Names of the three evidence sets.
EVIDENCE = ("tables", "text", "both")
#: Log-uniform prior of the model-error scale s (log-ratio units): from 5 % (the rig's
#: cycle-to-cycle repeatability of an index) to 2 (a factor e² ≈ 7 at one sigma: a model
#: that explains nothing).
SCALE_LO, SCALE_HI = 0.05, 2.0
#: The ESMOBC run the text terms read.
ESMOBC_SCENARIO = "fast-light"
#: Statistics each baseline run records (besides its indexes).
BASELINE_STATS = ("reversal_ratio",)
#: Statistics the ESMOBC run records.
ESMOBC_STATS = ("sat_frac", "harmonic_share", "lift_ratio", "err_xh2", "err_xh3", "err_xhe",
                "Me", "mu", "sigma")  # fmt: skip
#: Runs kept in the cache (each a few floats).
CACHE_RUNS = 40_000


def tables_log_likelihood(J: float, n: int) -> float:
    """ln L_tables for the squared log-ratio sum ``J`` over ``n`` cells, with the scale
    integrated over its log-uniform prior (module docstring)."""
    if not math.isfinite(J):
        return -math.inf
    J = max(J, 1e-12)
    k = 0.5 * n
    upper = gammainc(k, J / (2 * SCALE_LO**2))
    lower = gammainc(k, J / (2 * SCALE_HI**2))
    mass = upper - lower
    if not mass > 0:
        # J so large (or small) that the integral underflows: the scale sits at its bound.
        s = SCALE_HI if n * SCALE_HI**2 < J else SCALE_LO
        return (
            -k * math.log(2 * math.pi * s * s)
            - J / (2 * s * s)
            - math.log(math.log(SCALE_HI / SCALE_LO))
        )
    return (
        -k * math.log(2 * math.pi)
        - math.log(math.log(SCALE_HI / SCALE_LO))
        + math.log(0.5)
        - k * math.log(J / 2)
        + gammaln(k)
        + math.log(mass)
    )


@dataclass(frozen=True)
class Outcome:
    """One rig's evaluation.

    ``stats`` maps :func:`~ehakit.evidence.terms.stat_key` keys (``slow-light/pid/Me``,
    ``fast-light/esmobc/sat_frac`` ...) to simulated values (NaN if the run diverged);
    ``J`` is the tables' squared log-ratio sum, ``log_tables``/``log_text`` the two
    log-likelihoods, ``terms`` each text term's statistic, ``diverged`` the runs that did.
    """

    overrides: dict[str, float]
    readings: dict[str, str]
    stats: dict[str, float]
    J: float
    log_tables: float
    log_text: float
    terms: dict[str, float]
    diverged: tuple[str, ...] = ()

    def log_likelihood(self, evidence: str) -> float:
        """The log-likelihood under ``tables``, ``text`` or ``both``."""
        if evidence == "tables":
            return self.log_tables
        if evidence == "text":
            return self.log_text
        return self.log_tables + self.log_text


@dataclass
class Likelihood:
    """Evaluates rigs of ``prior`` under the paper's evidence (module docstring).

    Parameters
    ----------
    prior : Prior
        The parameters and their ranges.
    evidence : str
        ``tables``, ``text`` or ``both``: which log-likelihood :meth:`__call__` returns.
    cells : sequence of Cell, optional
        The baseline cells (default: the paper's 27); tests pass a known rig's.
    scenarios : mapping, optional
        Scenario objects by name, replacing the shipped ones (tests use short ones).
    terms : tuple of Term
        The qualitative terms (default: all of :data:`~ehakit.evidence.terms.TERMS`).
    base : str
        The preset every rig starts from.
    workers : int, optional
        Threads of the batch engine (None: all cores).
    """

    prior: Prior
    evidence: str = "both"
    cells: Sequence[Cell] | None = None
    scenarios: Mapping[str, Scenario] = field(default_factory=dict)
    terms: tuple[Term, ...] = TERMS
    base: str = BASE
    workers: int | None = None

    def __post_init__(self) -> None:
        if self.evidence not in EVIDENCE:
            raise ParameterError(f"evidence {self.evidence!r}; choose from {', '.join(EVIDENCE)}")
        self.cells = list(baseline_cells() if self.cells is None else self.cells)
        if any(c.controller not in BASELINES for c in self.cells):
            raise ValueError("only baseline cells may enter the likelihood (ESMOBC's are held out)")
        self._base = load_rig(self.base)
        names = {c.scenario for c in self.cells} | {ESMOBC_SCENARIO, "slow-light"}
        self._scen = {n: self.scenarios.get(n) or load_scenario(n) for n in sorted(names)}
        self._baselines = {
            (c, r): make_controller(c, gain_units=r) for c in BASELINES for r in GAIN_UNITS
        }
        self._esmobc = make_controller("esmobc")
        self._cache: OrderedDict[tuple, dict[str, float]] = OrderedDict()
        self.evaluations = 0
        self.runs_simulated = 0
        self.blob_names = self._blob_names()

    # ----------------------------------------------------------------- runs
    def _pairs(self) -> list[tuple[str, str]]:
        """(scenario, baseline) pairs the cells and terms need."""
        pairs = {(c.scenario, c.controller) for c in self.cells}
        pairs |= {(s, c) for s in ("slow-light", ESMOBC_SCENARIO) for c in BASELINES}
        return sorted(pairs)

    def _remember(self, key: tuple, value: dict[str, float]) -> None:
        self._cache[key] = value
        self._cache.move_to_end(key)
        while len(self._cache) > CACHE_RUNS:
            self._cache.popitem(last=False)

    def simulate(self, points: Sequence[tuple[dict, dict]]) -> list[tuple[dict, tuple]]:
        """Statistics and diverged runs of each ``(overrides, readings)`` rig."""
        rigs, stats, failed = [], [dict() for _ in points], [[] for _ in points]
        for i, (overrides, _) in enumerate(points):
            try:
                rigs.append(self._base.with_overrides(overrides))
            except ParameterError as exc:
                rigs.append(None)
                failed[i].append(f"invalid rig: {exc}")
        wanted: dict[str, list] = {"baseline": [], "esmobc": []}
        for i, ((overrides, readings), rig) in enumerate(zip(points, rigs, strict=True)):
            if rig is None:
                continue
            rig_key = tuple(sorted(overrides.items()))
            for scen, ctrl in self._pairs():
                reading = readings.get(ctrl, "rad-rad/s")
                key = (rig_key, scen, ctrl, reading)
                wanted["baseline"].append(
                    (i, key, scen, ctrl, self._baselines[(ctrl, reading)], rig)
                )
            key = (rig_key, ESMOBC_SCENARIO, "esmobc", "")
            wanted["esmobc"].append((i, key, ESMOBC_SCENARIO, "esmobc", self._esmobc, rig))
        for kind, items in wanted.items():
            todo = {}
            for item in items:
                if item[1] in self._cache:
                    self._cache.move_to_end(item[1])
                else:
                    todo.setdefault(item[1], item)
            if todo:
                self._run(kind, list(todo.values()))
            for i, key, scen, ctrl, _, _ in items:
                got = self._cache[key]
                for name, value in got.items():
                    if name != "reason":
                        stats[i][stat_key(scen, ctrl, name)] = value
                if got.get("reason"):
                    failed[i].append(f"{scen}/{ctrl}: {got['reason']}")
        return [(s, tuple(f)) for s, f in zip(stats, failed, strict=True)]

    def _run(self, kind: str, items: list) -> None:
        """Simulate ``items`` (one batch call) and cache each run's statistics."""
        specs = [RunSpec(ctrl, self._scen[scen], rig) for _, _, scen, _, ctrl, rig in items]
        full = kind == "esmobc"
        reduce = esmobc_reduction if full else baseline_reduction
        batch = simulate_batch(specs, workers=self.workers, keep_logs=full, reduce=reduce)
        names = ESMOBC_STATS if full else (*INDEX_COLUMNS, *BASELINE_STATS)
        for (_, key, *_), row in zip(items, batch.table.itertuples(index=False), strict=True):
            value = {}
            for name in names:
                column = INDEX_COLUMNS.get(name, name)
                value[name] = math.nan if row.diverged else float(getattr(row, column))
            value["reason"] = row.reason if row.diverged else ""
            self._remember(key, value)
        self.runs_simulated += len(items)

    # ----------------------------------------------------------------- scoring
    def score(self, overrides: dict, readings: dict, stats: dict, diverged: tuple) -> Outcome:
        """The log-likelihoods of one simulated rig."""
        J = 0.0
        for c in self.cells:
            sim = stats.get(stat_key(c.scenario, c.controller, c.index), math.nan)
            J += log_ratio(sim, c.paper) ** 2
        values = {t.name: float(t.value(stats)) for t in self.terms}
        log_text = float(sum(t.log_likelihood(values[t.name]) for t in self.terms))
        return Outcome(
            overrides=overrides,
            readings=readings,
            stats=stats,
            J=J,
            log_tables=tables_log_likelihood(J, len(self.cells)),
            log_text=log_text,
            terms=values,
            diverged=diverged,
        )

    def evaluate(self, z: np.ndarray) -> list[Outcome | None]:
        """Outcome of every row of ``z`` (None outside the prior's cube)."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        inside = self.prior.inside(z)
        points = [self.prior.decode(row) for row in z[inside]]
        self.evaluations += len(points)
        done = iter(self.simulate(points))
        out: list[Outcome | None] = []
        for row_inside, row in zip(inside, z, strict=True):
            if not row_inside:
                out.append(None)
                continue
            overrides, readings = self.prior.decode(row)
            stats, diverged = next(done)
            out.append(self.score(overrides, readings, stats, diverged))
        return out

    # ----------------------------------------------------------------- sampler API
    def _blob_names(self) -> tuple[str, ...]:
        names = ["log_tables", "log_text", "J", "scale"]
        names += [stat_key(c.scenario, c.controller, c.index) for c in self.cells]
        names += [f"term/{t.name}" for t in self.terms]
        names += [stat_key(ESMOBC_SCENARIO, "esmobc", s) for s in ESMOBC_STATS]
        return tuple(dict.fromkeys(names))

    def blobs(self, outcome: Outcome | None) -> np.ndarray:
        """The values of :attr:`blob_names` for one outcome (NaN where unknown)."""
        if outcome is None:
            return np.full(len(self.blob_names), np.nan)
        n = len(self.cells)
        head = {
            "log_tables": outcome.log_tables,
            "log_text": outcome.log_text,
            "J": outcome.J,
            "scale": math.sqrt(outcome.J / (n + 1)),
        }
        terms = {f"term/{k}": v for k, v in outcome.terms.items()}
        return np.array(
            [head.get(k, terms.get(k, outcome.stats.get(k, math.nan))) for k in self.blob_names]
        )

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """emcee's vectorised log-probability: rows ``[log posterior, *blobs]``."""
        outcomes = self.evaluate(z)
        rows = []
        for o in outcomes:
            lp = -np.inf if o is None else o.log_likelihood(self.evidence)
            rows.append(np.concatenate([[lp if math.isfinite(lp) else -np.inf], self.blobs(o)]))
        return np.array(rows)


__all__ = ["EVIDENCE", "SCALE_HI", "SCALE_LO", "Likelihood", "Outcome", "tables_log_likelihood"]
