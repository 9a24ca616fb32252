"""The paper's comparison on every member of an ensemble of rigs, through the batch engine.

Each member runs every controller on every scenario with its own gain reading
(:func:`~ehakit.comparison.readings.with_readings`; a controller the user gave gains for
keeps them).
Members are simulated a chunk at a time with :func:`~ehakit.sim.batch.simulate_batch` and
each chunk is reduced before the next starts, so no more than one chunk's logs are held:

- every run's indexes (:data:`ehakit.metrics.INDEXES`), kept per member;
- for controllers whose law reads the ESMO, the error ratio of each estimate over the
  index window (:func:`ehakit.estimation.error_ratios`, from the run's full log; only
  these runs keep full logs, and their relief-valve check runs on them);
- the tracking error over the index window at :data:`ENVELOPE_POINTS` instants, for the
  envelopes of :mod:`ehakit.comparison.figures` (a ``simulate_batch(reduce=...)``
  reduction of the engine's index window, which costs no simulation).

A member run that the pre-run checks refuse (:mod:`ehakit.sim.preflight`) or that diverges
has NaN indexes and is listed in ``problems``; bands leave it out and say so.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ehakit.comparison.readings import with_readings
from ehakit.control.base import Controller
from ehakit.estimation import ESTIMATES, error_ratios
from ehakit.evidence.ensemble import Ensemble
from ehakit.metrics import INDEXES
from ehakit.params.spec import ParameterError
from ehakit.scenario import Scenario
from ehakit.sim.batch import RunSpec, Window, simulate_batch
from ehakit.sim.kernel import COL

#: Members simulated (and reduced) at a time: bounds the memory of the kept full logs
#: (an ESMOBC member keeps 3 logs, 16.6 MB at the paper's scenarios).
CHUNK_MEMBERS = 8
#: Instants of the index window at which the tracking-error envelopes are kept.
ENVELOPE_POINTS = 500


@dataclass(frozen=True)
class EnsembleRuns:
    """What every member's runs gave, as arrays over (member, scenario, controller).

    ``indexes[name]`` and ``estimates[name]`` (NaN where a controller has no ESMO, or the
    run gave no value) are ``(members, scenarios, controllers)`` arrays; ``errors[(s, c)]``
    is the ``(members, ENVELOPE_POINTS)`` tracking error [deg] at ``envelope_time[s]``
    [s] (NaN rows for runs without a value); ``problems`` lists ``{"member", "scenario",
    "controller", "kind" ("refused" or "diverged"), "reason"}``.
    """

    ensemble: Ensemble
    source: str
    scenarios: tuple[str, ...]
    controllers: tuple[str, ...]
    readings: tuple[Mapping[str, str], ...]
    indexes: dict[str, np.ndarray]
    estimates: dict[str, np.ndarray]
    errors: dict[tuple[str, str], np.ndarray]
    envelope_time: dict[str, np.ndarray]
    problems: list[dict] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def weights(self) -> np.ndarray:
        """The members' normalised weights."""
        return self.ensemble.weights

    @property
    def names(self) -> list[str]:
        """The members' names, in order."""
        return [m.name for m in self.ensemble.members]


def resolve_ensemble(value: str, default: str) -> tuple[Ensemble | None, str, str]:
    """The ensemble ``--ensemble VALUE`` names: ``(ensemble, its name or path, "")``, or
    ``(None, "", why)`` for ``none`` and for the default when no ensemble is installed.

    Every member's rig is built here, so a bad file is refused (ParameterError naming it
    and the member) before anything runs.
    """
    from pathlib import Path

    from ehakit.evidence.ensemble import load_ensemble, shipped_ensembles

    text = str(value).strip()
    if text.lower() == "none":
        return None, "", "--ensemble none: the comparison is over the default rig only"
    if not text:
        raise ParameterError(
            "--ensemble '': give a shipped ensemble's name, a Parquet file or none"
        )
    if text == default and default not in shipped_ensembles() and not Path(text).is_file():
        return (
            None,
            "",
            (
                f"no ensemble is installed (the package ships no {default}.parquet yet): the "
                "comparison is over the default rig only"
            ),
        )
    try:
        ensemble = load_ensemble(text)
        for m in ensemble.members:
            try:
                m.rig(ensemble.base)
            except (ParameterError, ValueError, KeyError) as exc:
                raise ParameterError(f"member {m.name}: {exc}") from None
    except ParameterError as exc:
        raise ParameterError(f"--ensemble {text}: {exc}") from None
    return ensemble, text, ""


def envelope_picks(n_window: int) -> np.ndarray:
    """Indices of :data:`ENVELOPE_POINTS` samples spread evenly over an index window of
    ``n_window`` samples (first and last included)."""
    return np.linspace(0, n_window - 1, ENVELOPE_POINTS).round().astype(int)


#: The batch-table columns of the envelope's samples (:func:`envelope_reduction`).
ENVELOPE_COLUMNS = tuple(f"e1_deg_{k}" for k in range(ENVELOPE_POINTS))


def envelope_reduction(window: Window) -> dict[str, np.ndarray]:
    """A ``simulate_batch(reduce=...)`` reduction: each run's tracking error e1 [deg] at
    the :data:`ENVELOPE_POINTS` instants of :func:`envelope_picks` over its index window,
    one table column per instant (:data:`ENVELOPE_COLUMNS`). Works on the lean window
    (``e1`` column) and on full logs (``theta - ref`` from the index window's start)."""
    if "e1" in window.columns:
        e1 = window.columns["e1"]
    else:
        e1 = window.columns["theta"] - window.columns["ref"]
    start = window.runs[0].scenario.eval_start(window.sample_time) - int(window.first_sample[0])
    # A chunk's runs share their sample count and index window (simulate_batch's lanes).
    e1 = e1[:, start:]
    picked = np.degrees(e1[:, envelope_picks(e1.shape[1])])
    return {name: picked[:, k] for k, name in enumerate(ENVELOPE_COLUMNS)}


def run_ensemble(
    ensemble: Ensemble,
    controllers: Mapping[str, Controller],
    scenarios: Sequence[Scenario],
    *,
    source: str = "",
    fixed: frozenset[str] = frozenset(),
    seed: int = 0,
    chunk_members: int = CHUNK_MEMBERS,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
    stop: threading.Event | None = None,
) -> EnsembleRuns:
    """Run ``controllers`` x ``scenarios`` on every member of ``ensemble``.

    ``fixed`` names the controllers whose gains came from the user (no reading applied);
    ``seed`` is every run's sensor-noise seed; ``progress(members_done)`` is called after
    each chunk. Ctrl-C stops the batch (nothing is written here); so does ``stop`` being
    set, from another thread (:class:`KeyboardInterrupt` raised here, within one batch
    chunk).
    """
    from ehakit.sim.preflight import PreflightError, check_relief, check_rig_scenario

    started = time.perf_counter()
    members = ensemble.members
    n_m, n_s, n_c = len(members), len(scenarios), len(controllers)
    names = list(controllers)
    shape = (n_m, n_s, n_c)
    indexes = {k: np.full(shape, np.nan) for k in INDEXES}
    estimates = {k: np.full(shape, np.nan) for k in ESTIMATES}
    errors = {(s.name, c): np.full((n_m, ENVELOPE_POINTS), np.nan) for s in scenarios
              for c in names}  # fmt: skip
    ts = members[0].rig(ensemble.base).timing.sample_time  # the envelopes' time axis
    envelope_time = {
        s.name: (s.eval_start(ts) + envelope_picks(s.n_steps(ts) - s.eval_start(ts))) * ts
        for s in scenarios
    }
    problems: list[dict] = []
    uses_esmo = {c: getattr(type(ctrl), "uses_observer", None) == "esmo"
                 for c, ctrl in controllers.items()}  # fmt: skip
    readings = tuple(dict(m.readings) for m in members)

    def note(i: int, si: int, c: str, kind: str, reason: str) -> None:
        problems.append({"member": members[i].name, "scenario": scenarios[si].name,
                         "controller": c, "kind": kind, "reason": reason})  # fmt: skip

    def check(_: int = 0) -> None:
        if stop is not None and stop.is_set():
            raise KeyboardInterrupt("ensemble runs stopped")

    # Runs that are the same run (the same rig overrides, controller and gain reading: MCMC
    # ensembles repeat rigs under other readings, and a reading changes only the baselines)
    # are simulated once; ``outcome[key]`` is what it gave, copied to every twin.
    outcome: dict[tuple, tuple] = {}
    # The pre-run refusals (start inside the stroke, Nyquist, RK4 stability) depend on the
    # rig and the scenario only: checked once per pair, not once per controller and reading.
    refusal: dict[tuple, str | None] = {}

    def refused(rig_key: tuple, si: int, rig) -> str | None:
        if (rig_key, si) not in refusal:
            try:
                check_rig_scenario(rig, scenarios[si])
                refusal[(rig_key, si)] = None
            except (PreflightError, ParameterError, ValueError) as exc:
                refusal[(rig_key, si)] = str(exc)
        return refusal[(rig_key, si)]

    def fill(i: int, si: int, ci: int, got: tuple) -> None:
        if got[0] != "ok":
            note(i, si, names[ci], got[0], got[1])
            return
        _, values, ratios, envelope = got
        for k in INDEXES:
            indexes[k][i, si, ci] = values[k]
        for k in ratios:
            estimates[k][i, si, ci] = ratios[k]
        errors[(scenarios[si].name, names[ci])][i] = envelope

    for first in range(0, n_m, max(1, int(chunk_members))):
        check()
        chunk = range(first, min(n_m, first + max(1, int(chunk_members))))
        logged: list[tuple[tuple, RunSpec]] = []
        windowed: list[tuple[tuple, RunSpec]] = []
        twins: dict[tuple, list[tuple[int, int, int]]] = {}
        for i in chunk:
            rig = members[i].rig(ensemble.base)
            mine = with_readings(controllers, members[i].readings, fixed)
            rig_key = tuple(sorted(members[i].overrides.items()))  # the rig is base + these
            for si, scen in enumerate(scenarios):
                for ci, c in enumerate(names):
                    ctrl = mine[c]
                    key = (rig_key, si, ci, getattr(ctrl, "gain_units", None))
                    if key in outcome:
                        fill(i, si, ci, outcome[key])
                        continue
                    if key in twins:
                        twins[key].append((i, si, ci))
                        continue
                    twins[key] = [(i, si, ci)]
                    why = refused(rig_key, si, rig)  # refusals only; warnings are the default's
                    if why is not None:
                        outcome[key] = ("refused", why)
                        continue
                    spec = RunSpec(ctrl, scen, rig, seed)
                    (logged if uses_esmo[c] else windowed).append((key, spec))
        for runs, full in ((logged, True), (windowed, False)):
            if not runs:
                continue
            batch = simulate_batch(
                [r[1] for r in runs], workers=workers, keep_logs=full, progress=check,
                reduce=envelope_reduction,
            )  # fmt: skip
            table = batch.table
            envelope = table[list(ENVELOPE_COLUMNS)].to_numpy()
            for row, (key, spec) in enumerate(runs):
                if bool(table["diverged"].iloc[row]):
                    at = float(table["diverge_time"].iloc[row])
                    why = table["reason"].iloc[row]
                    outcome[key] = ("diverged", f"at t = {at:.4g} s: {why}")
                    continue
                ratios: dict[str, float] = {}
                if full:
                    log = batch.logs[row]
                    try:
                        check_relief(spec.rig, spec.scenario, log)
                    except PreflightError as exc:
                        outcome[key] = ("refused", str(exc))
                        continue
                    columns = {k: log[:, COL[k]] for k in COL}
                    start = spec.scenario.eval_start(spec.rig.timing.sample_time)
                    got = error_ratios(columns, spec.controller.model,
                                       spec.rig.timing.sample_time, start)  # fmt: skip
                    ratios = {k: float(got[k]) for k in ESTIMATES}
                values = {k: float(table[k].iloc[row]) for k in INDEXES}
                outcome[key] = ("ok", values, ratios, envelope[row])
            del batch
        for key, places in twins.items():
            for i, si, ci in places:
                fill(i, si, ci, outcome[key])
        if progress is not None:
            progress(chunk.stop)
    return EnsembleRuns(
        ensemble=ensemble,
        source=source,
        scenarios=tuple(s.name for s in scenarios),
        controllers=tuple(names),
        readings=readings,
        indexes=indexes,
        estimates=estimates,
        errors=errors,
        envelope_time=envelope_time,
        problems=problems,
        seconds=time.perf_counter() - started,
    )


__all__ = [
    "CHUNK_MEMBERS",
    "ENVELOPE_COLUMNS",
    "ENVELOPE_POINTS",
    "EnsembleRuns",
    "envelope_picks",
    "envelope_reduction",
    "resolve_ensemble",
    "run_ensemble",
]
