"""The tuning objective: indexes over scenarios and plant variations, relative to the paper.

For a candidate c, every scenario s and every plant variation v of the tuning set is
simulated; the per-scenario means over the variations are divided by the same means for
the **paper's ESMOBC gains** on the same runs (the yardstick, for every tuned controller so
that objective values compare across controllers):

    me_s = mean_v Me(c, s, v) / mean_v Me(ESMOBC paper, s, v)      (likewise mu_s, tv_s)

    J = sum_s [ me_s + mu_s
                + w * ( max(0, me_s - g_me) + max(0, mu_s - g_mu) + max(0, tv_s - g_tv) ) ]

with w = ``hinge_weight`` (10) and the goals g_me = 0.45, g_mu = g_tv = 0.95. The first
two terms reward smaller tracking errors; the hinges are zero exactly when the candidate
meets the issue's target (Me at most halved, mu_e and the chattering TV(u) no worse than
the paper's ESMOBC) with 5 % to spare, so that it still holds on plants the search never
saw, and grow steeply otherwise. The paper's ESMOBC scores
J = 3 (2 + w (0.55 + 0.05 + 0.05)) = 25.5.

A rejected candidate (see :mod:`ehakit.tuning.stability`) scores ``REJECTED * (1 +
violation)``, far above any accepted one, so CMA-ES ranks it last while the violation
still points back towards the feasible region.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ehakit.control import Controller
from ehakit.observers.esmo import ESMO
from ehakit.params.rig import Rig
from ehakit.scenario import Scenario
from ehakit.tuning.space import SearchSpace, paper_controller
from ehakit.tuning.stability import LoopRule, StabilityRules, check_observer, observer_slopes
from ehakit.tuning.variations import Variation

REJECTED = 1e6
#: Indexes the objective and the reports use (names of ehakit.metrics.INDEXES).
USED = ("Me_deg", "mu_deg", "sigma_deg", "u_tv", "sat_frac")


@dataclass(frozen=True)
class Weights:
    """Objective constants (module docstring): the hinge weight w and the goals g_me,
    g_mu, g_tv, all ratios to the paper ESMOBC [-]."""

    hinge_weight: float = 10.0
    me_goal: float = 0.45
    mu_goal: float = 0.95
    tv_goal: float = 0.95

    def to_dict(self) -> dict:
        """Plain-data form for reports."""
        return {"hinge_weight": self.hinge_weight, "me_goal": self.me_goal,
                "mu_goal": self.mu_goal, "tv_goal": self.tv_goal}  # fmt: skip


def score(ratios: Mapping[str, Mapping[str, float]], weights: Weights) -> float:
    """J from per-scenario ratios ``{scenario: {"Me": me_s, "mu": mu_s, "tv": tv_s}}``."""
    w = weights.hinge_weight
    total = 0.0
    for r in ratios.values():
        me, mu, tv = r["Me"], r["mu"], r["tv"]
        hinges = (
            max(0.0, me - weights.me_goal)
            + max(0.0, mu - weights.mu_goal)
            + max(0.0, tv - weights.tv_goal)
        )
        total += me + mu + w * hinges
    return float(total)


@dataclass
class Evaluation:
    """One evaluated candidate.

    ``z`` unit-cube point; ``values`` the tuned settings; ``status`` "ok", "rejected"
    (analysis, not simulated) or "unstable" (a run diverged or the margin run failed);
    ``f`` the value CMA-ES sees; ``J`` the objective (None unless ok); ``means`` per
    scenario the mean indexes over the variations; ``ratios`` per scenario me/mu/tv;
    ``margin`` the margin run's Me [deg], sat_frac and diverged flag.
    """

    z: list[float]
    values: dict[str, float]
    status: str
    f: float
    J: float | None = None
    reason: str = ""
    means: dict[str, dict[str, float]] = field(default_factory=dict)
    ratios: dict[str, dict[str, float]] = field(default_factory=dict)
    margin: dict[str, float | bool] = field(default_factory=dict)
    generation: int = -1
    index: int = -1

    def to_dict(self) -> dict:
        """Plain-data form (JSON lines of the evaluation log)."""
        return {
            "generation": self.generation,
            "index": self.index,
            "status": self.status,
            "f": self.f,
            "J": self.J,
            "reason": self.reason,
            "values": self.values,
            "z": self.z,
            "means": self.means,
            "ratios": self.ratios,
            "margin": self.margin,
        }


def tuning_scenarios(scenarios: Sequence[Scenario], duration: float | None) -> list[Scenario]:
    """The scenarios shortened to ``duration`` [s] where longer (evaluation window kept;
    None keeps them whole). The shipped slow scenarios run 40 s and evaluate the last 20 s;
    at 30 s the window starts after a 10 s transient instead of 20 s."""
    out = []
    for s in scenarios:
        if duration is not None and s.duration > duration:
            if s.eval_window > duration:
                raise ValueError(
                    f"tune duration {duration:g} s is shorter than {s.name}'s evaluation "
                    f"window {s.eval_window:g} s"
                )
            s = s.with_overrides({"duration": float(duration)})
        out.append(s)
    return out


class Objective:
    """Evaluate candidates of ``space`` for ``base`` on ``scenarios`` x ``variations``.

    Parameters
    ----------
    space : SearchSpace
        What is tuned.
    base : Controller
        The controller the tuned settings override (the paper's gains).
    rig : Rig
        Nominal truth rig; each variation scales it.
    scenarios : sequence of Scenario
        Tuning scenarios (possibly shortened, :func:`tuning_scenarios`).
    variations : sequence of Variation
        The tuning set of plant variations.
    rules : StabilityRules
        Stability margins.
    weights : Weights
        Objective constants.
    refs : mapping, optional
        Yardstick means ``{scenario: {index: value}}``; computed from the paper ESMOBC if
        None (a resumed search passes the stored ones).
    workers : int, optional
        Threads of the batch engine (None: all cores).
    """

    def __init__(
        self,
        space: SearchSpace,
        base: Controller,
        rig: Rig,
        scenarios: Sequence[Scenario],
        variations: Sequence[Variation],
        rules: StabilityRules | None = None,
        weights: Weights | None = None,
        refs: Mapping[str, Mapping[str, float]] | None = None,
        workers: int | None = None,
    ) -> None:
        self.space = space
        self.base = base
        self.rig = rig
        self.scenarios = list(scenarios)
        self.variations = list(variations)
        self.rules = rules or StabilityRules()
        self.weights = weights or Weights()
        self.workers = workers
        self.simulated_runs = 0
        names = [s.name for s in self.scenarios]
        if self.rules.margin_scenario in names:
            self.margin_scenario = self.scenarios[names.index(self.rules.margin_scenario)]
        else:
            self.margin_scenario = min(self.scenarios, key=lambda s: s.duration)
        self.margin_rig = rig.with_overrides(
            {"timing.sample_time": rig.timing.sample_time * self.rules.ts_margin}
        )
        self._slopes = observer_slopes(base.model, self.scenarios, rig)
        self.loop_rule = (
            LoopRule(base, rig, self.scenarios, self.rules) if self.rules.linear_loop else None
        )
        self._variant_rigs = [v.rig(rig) for v in self.variations]
        self.refs = {s: dict(v) for s, v in refs.items()} if refs is not None else self.paper_refs()

    # ----- runs --------------------------------------------------------------------------
    def _specs(self, controller: Controller):
        from ehakit.sim.batch import RunSpec

        specs = [
            RunSpec(controller, v.scenario(s), r, v.seed)
            for s in self.scenarios
            for v, r in zip(self.variations, self._variant_rigs, strict=True)
        ]
        return specs

    def _means(self, table, offset: int) -> tuple[dict, int]:
        """Per-scenario means of the runs in rows offset.. (one block per candidate)."""
        n_v = len(self.variations)
        means: dict[str, dict[str, float]] = {}
        diverged = 0
        for i, s in enumerate(self.scenarios):
            rows = table.iloc[offset + i * n_v : offset + (i + 1) * n_v]
            diverged += int(rows["diverged"].sum())
            means[s.name] = {k: float(rows[k].mean()) for k in USED}
        return means, diverged

    def _batch(self, specs, progress):
        from ehakit.sim.batch import simulate_batch

        self.simulated_runs += len(specs)
        return simulate_batch(specs, workers=self.workers, progress=progress).table

    def paper_refs(self) -> dict[str, dict[str, float]]:
        """Yardstick: the paper ESMOBC's mean indexes over the tuning set, per scenario."""
        table = self._batch(self._specs(paper_controller("esmobc")), None)
        means, diverged = self._means(table, 0)
        if diverged:
            n_v = len(self.variations)
            # Means over the finished runs only: say so rather than fail.
            for i, s in enumerate(self.scenarios):
                rows = table.iloc[i * n_v : (i + 1) * n_v]
                rows = rows[~rows["diverged"]]
                if rows.empty:
                    raise RuntimeError(f"the paper ESMOBC diverges on every variation of {s.name}")
                means[s.name] = {k: float(rows[k].mean()) for k in USED}
        return means

    # ----- evaluation --------------------------------------------------------------------
    def evaluate(
        self,
        zs: Sequence[Sequence[float]],
        progress: Callable[[int, int], None] | None = None,
        generation: int = -1,
    ) -> list[Evaluation]:
        """Evaluate the unit-cube points ``zs`` in one batch; ``progress(done, total)``
        is called with simulated runs."""
        from ehakit.sim.batch import RunSpec

        evals: list[Evaluation] = []
        specs = []
        owners: list[tuple[int, int]] = []  # (eval index, first row)
        ts = self.rig.timing.sample_time
        for i, z in enumerate(zs):
            z = [float(x) for x in z]
            values = self.space.values(z)
            try:
                ctrl = self.base.with_overrides(self.space.overrides(z))
            except Exception as exc:
                evals.append(
                    Evaluation(z, values, "rejected", REJECTED * 2, reason=f"invalid: {exc}")
                )
                continue
            # The observer margins are the ESMO's; other observers (e.g. the LESO) skip them.
            esmo = isinstance(ctrl.observer, ESMO)
            check = check_observer(ctrl.observer, self._slopes, ts, self.rules) if esmo else None
            if check is not None and not check.ok:
                evals.append(
                    Evaluation(z, values, "rejected", REJECTED * (1 + check.violation),
                               reason=check.reason)
                )  # fmt: skip
                continue
            if self.loop_rule is not None:
                lc = self.loop_rule.check(ctrl)
                if not lc.ok:
                    evals.append(
                        Evaluation(z, values, "rejected", REJECTED * (1 + lc.violation),
                                   reason=lc.reason)
                    )  # fmt: skip
                    continue
            evals.append(Evaluation(z, values, "pending", math.nan))
            owners.append((i, len(specs)))
            specs.extend(self._specs(ctrl))
            specs.append(
                RunSpec(ctrl, self.margin_scenario, self.margin_rig, self.variations[0].seed)
            )
        if specs:
            total = len(specs)
            cb = (lambda done: progress(done, total)) if progress else None
            table = self._batch(specs, cb)
            for i, first in owners:
                self._finish(evals[i], table, first)
        for j, e in enumerate(evals):
            e.generation, e.index = generation, j
        return evals

    def _finish(self, ev: Evaluation, table, first: int) -> None:
        means, diverged = self._means(table, first)
        n_runs = len(self.scenarios) * len(self.variations)
        m = table.iloc[first + n_runs]
        ev.margin = {
            "Me_deg": None if m["diverged"] else float(m["Me_deg"]),
            "sat_frac": None if m["diverged"] else float(m["sat_frac"]),
            "diverged": bool(m["diverged"]),
        }
        if diverged:
            ev.status, ev.f = "unstable", REJECTED * (1 + diverged / n_runs)
            ev.reason = f"{diverged} of {n_runs} runs diverged"
            return
        ev.means = means
        ms = self.margin_scenario.name
        me_nom = means[ms]["Me_deg"]
        limit = self.rules.me_factor * max(me_nom, self.refs[ms]["Me_deg"])
        k = self.rules.ts_margin
        if m["diverged"]:
            ev.status, ev.f = "unstable", REJECTED * 1.5
            ev.reason = f"diverged at {k:g} Ts on {ms} ({m['reason']})"
            return
        # A loop on the pump limit is a relay, not a stable loop with margin: allow no more
        # saturation than the paper ESMOBC shows on the same scenario, plus max_sat_frac.
        sat_excess = [
            (s, v["sat_frac"] - self.refs[s]["sat_frac"] - self.rules.max_sat_frac)
            for s, v in means.items()
        ]
        sat_margin = self.refs[ms]["sat_frac"] + self.rules.max_sat_frac
        worst = max(sat_excess, key=lambda p: p[1])
        if worst[1] > 0:
            ev.status, ev.f = "unstable", REJECTED * (1.1 + min(1.0, worst[1]))
            lim = self.refs[worst[0]]["sat_frac"] + self.rules.max_sat_frac
            ev.reason = (
                f"on the pump limit {100 * means[worst[0]]['sat_frac']:.3g} % of the time in "
                f"{worst[0]} (limit {100 * lim:.3g} %)"
            )
            return
        if m["sat_frac"] > sat_margin or not m["Me_deg"] <= limit:
            ev.status = "unstable"
            ev.f = REJECTED * (1.1 + min(1.0, float(m["Me_deg"]) / limit - 1.0 if limit else 1.0))
            ev.reason = (
                f"not bounded at {k:g} Ts on {ms}: Me {m['Me_deg']:.4g} deg "
                f"(limit {limit:.4g}), on the pump limit {100 * m['sat_frac']:.3g} % of the "
                f"time (limit {100 * sat_margin:.3g} %)"
            )
            return
        ev.ratios = {
            s: {
                "Me": v["Me_deg"] / self.refs[s]["Me_deg"],
                "mu": v["mu_deg"] / self.refs[s]["mu_deg"],
                "tv": v["u_tv"] / self.refs[s]["u_tv"],
            }
            for s, v in means.items()
        }
        ev.J = score(ev.ratios, self.weights)
        ev.status = "ok" if np.isfinite(ev.J) else "unstable"
        ev.f = ev.J if np.isfinite(ev.J) else REJECTED * 2

    def __call__(self, z: Sequence[float]) -> float:
        """f of one point (for quick use; the driver evaluates whole generations)."""
        return self.evaluate([z])[0].f


__all__ = ["REJECTED", "USED", "Evaluation", "Objective", "Weights", "score", "tuning_scenarios"]
