"""The optimiser driver: CMA-ES in the unit cube of log-gains, checkpointed every generation.

Generation 0 evaluates the starting point alone (the paper's gains unless told
otherwise), so the report always knows where the search began. Every later generation
asks CMA-ES (``cma``) for ``popsize`` candidates, evaluates them in one batch, tells the
values back, appends the evaluations to ``<controller>-evaluations.jsonl`` and pickles the
whole search state (the CMA-ES object, numpy's global random stream that ``cma`` draws
from, the yardstick, the best candidate and the history) to ``<controller>-checkpoint.pkl``
with an atomic rename. ``resume=True`` reloads that state and goes on with the next
generation, so nothing evaluated and checkpointed is evaluated again, and a resumed search
asks exactly the candidates an uninterrupted one would have: the same seed gives the same
search. The budget may be raised on resume; every other setting must match.
"""

from __future__ import annotations

import contextlib
import math
import pickle
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ehakit import jsonio
from ehakit.control import controller_class
from ehakit.params.rig import Rig
from ehakit.scenario import Scenario, load_scenario, scenario_names
from ehakit.tuning.objective import Evaluation, Objective, Weights, tuning_scenarios
from ehakit.tuning.space import SearchSpace, default_space, paper_controller
from ehakit.tuning.stability import StabilityRules
from ehakit.tuning.variations import TUNE_STREAM, Variation, sample_variations

CHECKPOINT_FORMAT = 1
#: Settings that may differ between a checkpoint and a resumed run.
RESUMABLE = ("budget", "holdout")
#: Largest tuning set and held-out set (plant variations).
MAX_VARIATIONS = 200
MAX_HOLDOUT = 1000


@dataclass(frozen=True)
class TuneSettings:
    """Everything that defines a tuning run (and must match when resuming).

    Attributes
    ----------
    controller : str
        esmobc, pid, pidvff or stw.
    rig : str
        Rig preset name or TOML path; "" means ``ehakit.params.presets.DEFAULT_RIG`` at
        call time.
    budget : int
        Candidates to evaluate, including the starting point (one candidate = every
        tuning scenario on every variation, plus the margin run).
    seed : int
        Seeds the CMA-ES stream, the tuning and held-out variations and the noise.
    n_variations : int
        Plant variations in the tuning set (the first is the nominal rig).
    spread : float
        Relative half-width of the variations' factors (0.2: ±20 %).
    holdout : int
        Held-out variations in the report (besides the nominal rig).
    popsize : int
        Candidates per generation; 0 means the CMA-ES default 4 + 3 ln(n).
    sigma0 : float
        Initial CMA-ES step, in unit-cube coordinates (0.2: a fifth of each log-range).
    tune_duration : float
        Scenarios longer than this [s] are shortened to it during tuning (their evaluation
        window kept); 0 keeps them whole. The held-out report always uses them whole.
    scenarios : tuple of str
        Scenario names or TOML paths; empty means the three shipped ones.
    scenario_overrides : dict
        ``{scenario name: {key: value}}`` applied to tuning and held-out scenarios alike
        (tests use it to shorten runs).
    start : dict
        Starting settings ``{key: value}`` instead of the paper's (tests start badly).
    rules, weights
        Stability margins and objective constants.
    """

    controller: str
    rig: str = ""
    budget: int = 200
    seed: int = 0
    n_variations: int = 8
    spread: float = 0.2
    holdout: int = 12
    popsize: int = 0
    sigma0: float = 0.2
    tune_duration: float = 30.0
    scenarios: tuple[str, ...] = ()
    scenario_overrides: dict = field(default_factory=dict)
    start: dict = field(default_factory=dict)
    rules: StabilityRules = field(default_factory=StabilityRules)
    weights: Weights = field(default_factory=Weights)

    def __post_init__(self) -> None:
        controller_class(self.controller)  # raises naming the known ones
        if self.budget < 1:
            raise ValueError(f"budget must be at least 1 evaluation, got {self.budget}")
        if self.n_variations < 1 or self.holdout < 1:
            raise ValueError("need at least one tuning and one held-out variation")
        # Checked before the search (the held-out set used to be drawn only after it).
        if self.n_variations > MAX_VARIATIONS:
            raise ValueError(
                f"--variations {self.n_variations}: allowed 1..{MAX_VARIATIONS} (every "
                "candidate runs every scenario on every variation)"
            )
        if self.holdout > MAX_HOLDOUT:
            raise ValueError(
                f"--holdout {self.holdout}: allowed 1..{MAX_HOLDOUT} (each held-out variation "
                "runs every scenario for the tuned and the paper gains)"
            )
        if not 0 <= self.spread < 1:
            raise ValueError(f"--spread {self.spread:g}: must be in [0, 1)")
        if self.popsize != 0 and self.popsize < 2:
            raise ValueError(f"--popsize {self.popsize}: 0 (CMA-ES default) or at least 2")
        if self.tune_duration < 0 or not math.isfinite(self.tune_duration):
            raise ValueError(f"--tune-duration {self.tune_duration:g}: 0 (whole) or positive [s]")

    def resolved(self) -> TuneSettings:
        """Copy with the controller lower-cased and the rig name fixed (DEFAULT_RIG now)."""
        from ehakit.params import presets

        rig = self.rig or presets.DEFAULT_RIG
        name = self.controller if ".py:" in self.controller else self.controller.lower()
        return replace(self, controller=name, rig=rig)

    def to_dict(self) -> dict:
        """Plain-data form (checkpoint, reports)."""
        out = asdict(self)
        out["scenarios"] = list(self.scenarios)
        return out


@dataclass
class SearchState:
    """The resumable state of one search."""

    settings: dict
    refs: dict
    es: object
    rng: dict
    generation: int = 0
    evaluations: int = 0
    simulated_runs: int = 0
    start: dict | None = None
    best: dict | None = None
    history: list[dict] = field(default_factory=list)
    elapsed: float = 0.0
    stopped: str = ""
    format: int = CHECKPOINT_FORMAT


@dataclass(frozen=True)
class Problem:
    """The built pieces of a run: rig, scenarios, variations, space, paper controller."""

    settings: TuneSettings
    rig: Rig
    scenarios: list[Scenario]
    tune_scenarios: list[Scenario]
    variations: list[Variation]
    space: SearchSpace
    paper: object


def paths(out: Path, controller: str) -> dict[str, Path]:
    """The files a run of ``controller`` writes into ``out`` (named by its registry name)."""
    c = controller_class(controller).name if ".py:" in controller else controller.lower()
    return {
        "checkpoint": out / f"{c}-checkpoint.pkl",
        "evaluations": out / f"{c}-evaluations.jsonl",
        "gains": out / f"{c}-tuned.toml",
        "report_md": out / f"{c}-report.md",
        "report_json": out / f"{c}-report.json",
    }


def build_problem(settings: TuneSettings) -> Problem:
    """Load the rig and scenarios and draw the tuning variations for ``settings``."""
    from ehakit.params.presets import load_rig

    s = settings.resolved()
    rig = load_rig(s.rig)
    names = list(s.scenarios) or scenario_names()
    scens = []
    for n in names:
        sc = load_scenario(n)
        over = s.scenario_overrides.get(sc.name)
        scens.append(sc.with_overrides(dict(over)) if over else sc)
    tune = tuning_scenarios(scens, s.tune_duration or None)
    variations = sample_variations(
        s.n_variations, s.seed, TUNE_STREAM, s.spread, include_nominal=True
    )
    return Problem(s, rig, scens, tune, variations, default_space(s.controller),
                   paper_controller(s.controller))  # fmt: skip


def make_objective(problem: Problem, refs: dict | None, workers: int | None) -> Objective:
    """The :class:`Objective` of ``problem`` (computes the yardstick if ``refs`` is None)."""
    s = problem.settings
    return Objective(
        problem.space, problem.paper, problem.rig, problem.tune_scenarios, problem.variations,
        s.rules, s.weights, refs=refs, workers=workers,
    )  # fmt: skip


def start_point(problem: Problem) -> np.ndarray:
    """Unit-cube start: the paper's settings overridden by ``settings.start``."""
    values = problem.space.of(problem.paper)
    unknown = sorted(set(problem.settings.start) - set(values))
    if unknown:
        raise ValueError(f"start: {unknown[0]!r} is not tuned; tuned: {', '.join(values)}")
    values.update({k: float(v) for k, v in problem.settings.start.items()})
    return problem.space.to_unit(values)


def popsize_of(settings: TuneSettings, dim: int) -> int:
    """Candidates per generation (CMA-ES default if ``settings.popsize`` is 0)."""
    return settings.popsize or 4 + int(3 * math.log(dim))


def _new_es(problem: Problem, x0: np.ndarray):
    try:
        import cma
    except ImportError as exc:  # pragma: no cover - cma is a declared dependency of tuning
        raise RuntimeError("ehakit tune needs the 'cma' package: pip install cma") from exc
    s = problem.settings
    opts = {
        "bounds": [0.0, 1.0],
        "popsize": popsize_of(s, problem.space.dim),
        "seed": s.seed + 1,  # cma reads seed 0 as "random": never pass it
        "verbose": -9,
        "tolfun": 1e-6,
        "tolx": 1e-5,
    }
    es = cma.CMAEvolutionStrategy(list(x0), s.sigma0, opts)
    return es, np.random.get_state(legacy=False)


def _save(path: Path, state: SearchState) -> None:
    from ehakit.outdir import atomic_path

    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        pickle.dump(asdict_shallow(state), fh)


def asdict_shallow(state: SearchState) -> dict:
    """The state as a dict (the CMA-ES object kept as is)."""
    return {k: getattr(state, k) for k in SearchState.__dataclass_fields__}


def load_state(path: Path) -> SearchState:
    """Read a checkpoint written by :func:`run_search`."""
    with open(path, "rb") as fh:
        data = pickle.load(fh)
    if data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: checkpoint format {data.get('format')} is not supported")
    return SearchState(**data)


def _check_resumable(saved: dict, now: dict, path: Path) -> None:
    for key in sorted(set(saved) | set(now)):
        if key in RESUMABLE:
            continue
        if saved.get(key) != now.get(key):
            raise ValueError(
                f"{path} was written with {key} = {saved.get(key)!r}, this run has "
                f"{now.get(key)!r}; start afresh with --force or use the same settings"
            )


def _append_log(path: Path, evals: list[Evaluation]) -> None:
    from ehakit.outdir import appending

    with appending(path), open(path, "a") as fh:  # recorded by the output folder
        for e in evals:
            fh.write(jsonio.dumps(_clean(e.to_dict()), indent=None) + "\n")


def _truncate_log(path: Path, keep: int) -> None:
    """Drop log lines beyond ``keep`` (a generation evaluated after the last checkpoint)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    if len(lines) > keep:
        from ehakit.outdir import write_text

        write_text(path, "".join(lines[:keep]))


def _clean(obj):
    """NaN to None, numpy scalars to Python, recursively (±inf stays: jsonio writes "inf")."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return None if math.isnan(obj) else float(obj)  # ±inf: written as "inf" (jsonio)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def preflight(settings: TuneSettings, out: Path, resume: bool, force: bool) -> None:
    """Raise the error a run with these arguments would meet at its start, changing
    nothing: an existing earlier run without ``force``/``resume``, ``resume`` without a
    checkpoint or with settings that differ from the checkpoint's."""
    from ehakit.params.presets import DEFAULT_RIG, load_rig

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} exists and is not a directory")
    load_rig(settings.rig or DEFAULT_RIG)  # a bad rig file is refused before OUT is touched
    s = settings.resolved()
    names = list(s.scenarios) or scenario_names()
    tuning_scenarios([load_scenario(n) for n in names], s.tune_duration or None)
    files = paths(out, settings.controller)
    if resume:
        if not files["checkpoint"].exists():
            raise FileNotFoundError(f"nothing to resume: {files['checkpoint']} does not exist")
        saved = load_state(files["checkpoint"]).settings
        _check_resumable(saved, _clean(settings.resolved().to_dict()), files["checkpoint"])
        return
    present = [p for p in files.values() if p.exists()]
    if present and not force:
        raise FileExistsError(
            f"{present[0]} exists (an earlier tuning of {settings.controller}); use --resume "
            "to continue it or --force to start afresh"
        )
    from ehakit.outdir import check_output

    names = tuple(p.name for p in files.values())
    check_output(out, "tune", force=force, resume=resume, accumulate=True,
                 planned=names + SUMMARY_FILES, can_resume=True)  # fmt: skip
    lam = popsize_of(settings, default_space(settings.controller).dim)
    if settings.budget < 1 + lam:
        raise ValueError(
            f"--budget {settings.budget} is below one CMA-ES population ({lam} candidates "
            f"for {settings.controller}, after the start point): the search would evaluate "
            f"only the start point; give --budget {1 + lam} or more"
        )


def prepare_out(out: Path, controller: str, resume: bool, force: bool) -> None:
    """Refuse to overwrite an earlier run of ``controller`` in ``out`` unless ``force``
    or ``resume`` (which needs its checkpoint); create ``out``. Run it inside
    :func:`tune_folder`, whose output-folder rule deletes (``force``) only ehakit's files."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} exists and is not a directory")
    files = paths(out, controller)
    if resume:
        if not files["checkpoint"].exists():
            raise FileNotFoundError(f"nothing to resume: {files['checkpoint']} does not exist")
        return
    present = [p for p in files.values() if p.exists()]
    if present and not force:
        raise FileExistsError(
            f"{present[0]} exists (an earlier tuning of {controller}); use --resume to "
            "continue it or --force to start afresh"
        )
    out.mkdir(parents=True, exist_ok=True)  # --force: the output-folder rule deleted them


SUMMARY_FILES = ("summary.md", "summary.json")


@contextlib.contextmanager
def tune_folder(out: Path, controller: str, resume: bool, force: bool):
    """The output-folder rule for ``tune``: OUT collects one tuning per controller (runs of
    other controllers are kept); ``force`` replaces only this controller's files that
    ehakit wrote, and a file of that name that ehakit did not write is refused."""
    from ehakit.outdir import output_folder

    names = tuple(p.name for p in paths(Path(out), controller).values())
    with output_folder(
        out, "tune", force=force, resume=resume, accumulate=True,
        planned=names + SUMMARY_FILES, replace=names if force else (), can_resume=True,
    ) as folder:  # fmt: skip
        yield folder


def run_search(
    settings: TuneSettings,
    out: Path,
    resume: bool = False,
    workers: int | None = None,
    progress: Callable[[dict], None] | None = None,
) -> tuple[SearchState, Problem, Objective]:
    """Run (or resume) the CMA-ES search; returns the final state, problem and objective.

    ``progress`` is called with a dict: ``event`` ("runs" with ``done``/``total`` runs of
    the current batch, or "generation" with ``generation``, ``evaluations``, ``budget``,
    ``best_J``, ``gen_best_f``, ``rejected``, ``unstable``, ``seconds``).
    """
    problem = build_problem(settings)
    s = problem.settings
    files = paths(out, s.controller)
    now = _clean(s.to_dict())
    if resume:
        state = load_state(files["checkpoint"])
        _check_resumable(state.settings, now, files["checkpoint"])
        state.settings = now
        _truncate_log(files["evaluations"], state.evaluations)
        objective = make_objective(problem, state.refs, workers)
    else:
        objective = make_objective(problem, None, workers)
        es, rng = _new_es(problem, start_point(problem))
        state = SearchState(settings=now, refs=objective.refs, es=es, rng=rng)

    def runs_cb(done: int, total: int) -> None:
        if progress:
            progress({"event": "runs", "done": done, "total": total})

    def record(evals: list[Evaluation], seconds: float) -> None:
        state.evaluations += len(evals)
        state.simulated_runs = state.simulated_runs + objective.simulated_runs
        objective.simulated_runs = 0
        ok = [e for e in evals if e.status == "ok"]
        for e in ok:
            if state.best is None or state.best["J"] > e.J:
                state.best = _clean(e.to_dict())
        entry = {
            "generation": state.generation,
            "evaluations": state.evaluations,
            "gen_best_f": min(e.f for e in evals),
            "gen_median_f": float(np.median([e.f for e in evals])),
            "best_J": state.best["J"] if state.best else None,
            "rejected": sum(e.status == "rejected" for e in evals),
            "unstable": sum(e.status == "unstable" for e in evals),
            "sigma": float(getattr(state.es, "sigma", math.nan)),
            "seconds": seconds,
        }
        state.history.append(_clean(entry))
        state.elapsed += seconds
        _append_log(files["evaluations"], evals)
        state.generation += 1
        _save(files["checkpoint"], state)
        if progress:
            progress({"event": "generation", "budget": s.budget, **entry})

    if state.generation == 0:
        t0 = time.perf_counter()
        first = objective.evaluate([start_point(problem)], runs_cb, generation=0)
        state.start = _clean(first[0].to_dict())
        record(first, time.perf_counter() - t0)

    lam = popsize_of(s, problem.space.dim)
    while state.evaluations + lam <= s.budget:
        if state.es.stop():
            state.stopped = ", ".join(f"{k}={v}" for k, v in state.es.stop().items())
            break
        t0 = time.perf_counter()
        np.random.set_state(state.rng)
        zs = state.es.ask()
        evals = objective.evaluate(zs, runs_cb, generation=state.generation)
        state.es.tell(zs, [e.f for e in evals])
        state.rng = np.random.get_state(legacy=False)
        record(evals, time.perf_counter() - t0)
    return state, problem, objective


__all__ = [
    "Problem",
    "SearchState",
    "TuneSettings",
    "build_problem",
    "load_state",
    "make_objective",
    "paths",
    "popsize_of",
    "preflight",
    "prepare_out",
    "run_search",
    "start_point",
]
