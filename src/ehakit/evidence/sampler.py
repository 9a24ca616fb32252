"""The posterior sampler: adaptive-tempered SMC (SMCPy) on the batch engine, resumable.

Why sequential Monte Carlo: the posterior is multimodal (several joint modes of equal
height were found by the first, emcee-based round, whose walkers stuck in whichever mode
they started near) over a 13-dimensional cube with discrete coordinates (delay, gain
readings) read by floor. Adaptive tempering starts from the prior, so it cannot miss a
mode the prior gives mass to; it moves the particle cloud through ``prior × L^φ`` with
``φ`` from 0 to 1, each step chosen so that the effective sample size of the reweighted
cloud is ``target_ess`` of the particles, resamples, and rejuvenates each particle by
Metropolis random-walk steps whose covariance is the cloud's own (scaled by the observed
acceptance). Modes keep their weights through the resampling, and the product of the
stages' mean incremental weights estimates the **log evidence** ``log Z`` of the
posterior, which the conflict statistic needs (:mod:`ehakit.evidence.report`).

Why SMCPy (NASA's ``smcpy``, ``AdaptiveSampler``/``MaxStepSampler`` with a
``VectorMCMCKernel``): its log-likelihood receives *all* particles of a Metropolis step at
once, which is one :func:`~ehakit.sim.simulate_batch` call per step (lanes full). The
issue named Chopin's ``particles``; its current release (0.4) requires ``numpy < 2``,
which would downgrade the whole project (the bench extra's ``bdsim`` needs numpy 2), so it
is not used. ``MaxStepSampler`` caps the number of tempering stages (``Budget.max_stages``):
after 80 % of them the exponent is pushed towards 1 geometrically, so a run always ends;
the stages' ESS in the diagnostics says whether the cap cost accuracy.

The sampler's coordinates are ``x = Φ⁻¹(z)`` (standard normal a priori; :func:`to_cube`):
the prior stays the prior's uniform cube, but no random-walk proposal falls outside it (on
the cube itself most proposals of a 13-dimensional cloud left it and were wasted).

Resumable, nothing lost: every batch of evaluations is appended to a persistent cache
(``evaluations/chunk-NNNNN.parquet``: sampler coordinates, log-likelihood, every blob of
:class:`~ehakit.evidence.likelihood.Likelihood`), written as it goes. The SMC run is a
deterministic function of its seed and of the log-likelihood values, so ``--resume``
replays it from the seed and takes every evaluation already done from disk: the resumed
run is bit-identical to an uninterrupted one (tested), and a Ctrl-C loses at most the
batch in flight. When the run ends, ``state.json`` holds the settings, the final
particles, the stages and ``log Z``.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ehakit import jsonio

STATE = "state.json"
SETTINGS = "settings.json"
CHUNK = "evaluations/chunk-{:05d}.parquet"
Z_PREFIX = "x:"
LOG_LIKE = "log_like"
#: A log-likelihood of -inf (a rig outside the cube, a diverged run) enters the SMC as
#: this floor: its weight ``exp(φ·floor)`` is zero for any φ > 0, but ``0 · floor`` stays
#: finite at φ = 0 (SMCPy's tempered density multiplies before it adds).
LOG_LIKE_FLOOR = -1e30
ProgressFn = Callable[[dict], None]


class ResumeError(ValueError):
    """A run cannot be resumed as asked (other settings, damaged state)."""


@dataclass(frozen=True)
class Budget:
    """Sampler effort: ``particles`` in the cloud, ``mcmc_steps`` Metropolis steps per
    particle per tempering stage, the next exponent chosen for an ESS of ``target_ess``
    × particles, at most ``max_stages`` stages (then the exponent is forced to 1)."""

    name: str
    particles: int
    mcmc_steps: int
    target_ess: float = 0.5
    max_stages: int = 30

    def __post_init__(self) -> None:
        if self.particles < 4:
            raise ValueError(f"budget {self.name}: particles must be >= 4")
        if self.mcmc_steps < 1 or self.max_stages < 2:
            raise ValueError(f"budget {self.name}: mcmc_steps >= 1 and max_stages >= 2")
        if not 0 < self.target_ess < 1:
            raise ValueError(f"budget {self.name}: target_ess must be in (0, 1)")

    @property
    def evaluations(self) -> int:
        """Rig evaluations at most (the prior draw plus every stage's Metropolis steps)."""
        return self.particles * (1 + self.mcmc_steps * self.max_stages)


BUDGETS = {
    "smoke": Budget("smoke", particles=8, mcmc_steps=1, max_stages=2),
    "quick": Budget("quick", particles=24, mcmc_steps=1, max_stages=8),
    "standard": Budget("standard", particles=64, mcmc_steps=4, max_stages=12),
    "full": Budget("full", particles=160, mcmc_steps=4, max_stages=16),
}


@dataclass(frozen=True)
class Run:
    """A finished SMC run: the final particles ``z`` (n, d) in cube coordinates (equally
    weighted after the last resampling, duplicates included), their ``log_like`` and
    ``blobs`` (n, B) named by ``blob_names``, ``log_evidence`` and the ``stages``."""

    keys: tuple[str, ...]
    blob_names: tuple[str, ...]
    z: np.ndarray
    log_like: np.ndarray
    blobs: np.ndarray
    log_evidence: float
    stages: tuple[dict, ...]

    def blob(self, name: str) -> np.ndarray:
        return self.blobs[:, self.blob_names.index(name)]


class EvaluationStore:
    """Every evaluation of one run, ``x`` row → ``[log_like, *blobs]``, persisted as
    Parquet chunks in ``folder/evaluations`` (one per batch, atomic)."""

    def __init__(self, folder: Path, keys: tuple[str, ...], names: tuple[str, ...]):
        import pyarrow.parquet as pq

        self.folder, self.keys, self.names = Path(folder), keys, names
        self.rows: dict[bytes, np.ndarray] = {}
        self.chunks = 0
        while (self.folder / CHUNK.format(self.chunks)).is_file():
            table = pq.read_table(self.folder / CHUNK.format(self.chunks))
            z = np.column_stack([table[Z_PREFIX + k].to_numpy() for k in keys])
            v = np.column_stack([table[n].to_numpy() for n in (LOG_LIKE, *names)])
            for zi, vi in zip(z, v, strict=True):
                self.rows[np.ascontiguousarray(zi, dtype=float).tobytes()] = vi
            self.chunks += 1

    def __contains__(self, key: bytes) -> bool:
        return key in self.rows

    def __getitem__(self, key: bytes) -> np.ndarray:
        return self.rows[key]

    def add(self, z: np.ndarray, values: np.ndarray) -> None:
        """Remember ``values`` (rows ``[log_like, *blobs]``) of ``z`` and write a chunk."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from ehakit.outdir import atomic_path

        cols = {Z_PREFIX + k: z[:, i] for i, k in enumerate(self.keys)}
        cols.update({n: values[:, j] for j, n in enumerate((LOG_LIKE, *self.names))})
        path = self.folder / CHUNK.format(self.chunks)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:  # recorded by the output folder, then renamed
            pq.write_table(pa.table(cols), tmp)
        self.chunks += 1
        for zi, vi in zip(z, values, strict=True):
            self.rows[zi.tobytes()] = vi


def to_cube(x: np.ndarray) -> np.ndarray:
    """The prior's cube coordinates of sampler coordinates ``x`` (standard normal a
    priori): ``z = Φ(x)``, kept below 1."""
    from scipy.special import ndtr

    return np.minimum(ndtr(np.asarray(x, dtype=float)), np.nextafter(1.0, 0.0))


class _StoredLogLike:
    """SMCPy's log-likelihood of sampler coordinates ``x``: looks each particle up in the
    store, evaluates the rest in one call of ``likelihood`` (at ``z = Φ(x)``; rows
    ``[log_like, *blobs]``) and stores them."""

    def __init__(self, likelihood, store: EvaluationStore, tracker: dict):
        self.likelihood, self.store, self.tracker = likelihood, store, tracker

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        z = np.ascontiguousarray(np.asarray(inputs, dtype=float))
        keys = [row.tobytes() for row in z]
        todo = list(dict.fromkeys(k for k in keys if k not in self.store))
        if todo:
            x = np.array([np.frombuffer(k) for k in todo])
            rows = np.atleast_2d(self.likelihood(to_cube(x)))
            self.store.add(x, rows)
        self.tracker["evaluations"] += len(todo)
        self.tracker["replayed"] += len(keys) - len(todo)
        self.tracker["calls"] += 1
        if self.tracker.get("progress") is not None:
            self.tracker["progress"](dict(self.tracker["info"](), evaluated=len(todo)))
        ll = np.array([self.store[k][0] for k in keys], dtype=float)
        return np.where(np.isfinite(ll), ll, LOG_LIKE_FLOOR)


def _priors(d: int) -> list:
    from scipy.stats import norm

    return [norm(0.0, 1.0) for _ in range(d)]


def settings_of(likelihood, budget: Budget, seed: int) -> dict:
    """What a resumed run must share with the one in its folder."""
    out = {
        "evidence": getattr(likelihood, "evidence", ""),
        "keys": list(likelihood.prior.keys),
        "blob_names": list(likelihood.blob_names),
        "budget": asdict(budget),
        "seed": int(seed),
    }
    if hasattr(likelihood, "cells"):
        out["cells"] = [(c.scenario, c.controller, c.index, c.paper) for c in likelihood.cells]
        out["terms"] = [t.name for t in likelihood.terms]
    return out


def _check_settings(folder: Path, settings: dict) -> None:
    path = folder / SETTINGS
    try:
        mine = jsonio.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ResumeError(f"{path} is damaged ({exc}); start over with --force") from None
    theirs = jsonio.loads(jsonio.dumps(settings))
    if mine != theirs:
        diff = [k for k in theirs if jsonio.dumps(mine.get(k)) != jsonio.dumps(theirs[k])]
        raise ResumeError(
            f"{folder} holds a run with other settings ({', '.join(diff)}); "
            "use the same options, or --force to start over"
        )


def sample(
    folder: str | Path,
    likelihood,
    budget: Budget,
    *,
    seed: int = 1,
    resume: bool = False,
    progress: ProgressFn | None = None,
) -> dict:
    """Run (or replay and continue) the SMC of ``likelihood`` into ``folder``; return the
    state written to ``state.json``.

    ``likelihood`` is called with cube coordinates (n, d) and returns rows
    ``[log_like, *blobs]`` (:class:`~ehakit.evidence.likelihood.Likelihood`, or any object
    with ``prior.keys``, ``blob_names`` and that call: the tests' toy posteriors).
    """
    from ehakit.outdir import write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    settings = settings_of(likelihood, budget, seed)
    if resume and (folder / SETTINGS).is_file():
        _check_settings(folder, settings)
    elif any((folder / "evaluations").glob("chunk-*.parquet")):
        raise ResumeError(f"{folder} holds evaluations of an earlier run; use --resume or --force")
    else:
        write_text(folder / SETTINGS, jsonio.dumps(settings, indent=1))
    keys, names = tuple(likelihood.prior.keys), tuple(likelihood.blob_names)
    store = EvaluationStore(folder, keys, names)
    started, replayable = time.perf_counter(), len(store.rows)
    state = _run_smc(likelihood, store, budget, seed, progress)
    previous = _previous_state(folder)
    spent = time.perf_counter() - started
    state.update(
        settings=settings,
        evaluations=len(store.rows),
        evaluations_replayed=replayable,
        runs=int(getattr(likelihood, "runs_simulated", 0)) + int(previous.get("runs", 0)),
        wall_time_s=spent + float(previous.get("wall_time_s", 0.0)),
        load=[*previous.get("load", []), round(os.getloadavg()[0], 2)],
    )
    write_text(folder / STATE, jsonio.dumps(state, indent=None))
    return state


def _previous_state(folder: Path) -> dict:
    try:
        return jsonio.loads((folder / STATE).read_text())
    except (OSError, ValueError):
        return {}


def _run_smc(likelihood, store: EvaluationStore, budget: Budget, seed: int, progress) -> dict:
    from smcpy import VectorMCMC, VectorMCMCKernel
    from smcpy.smc.samplers import MaxStepSampler
    from smcpy.utils.storage import InMemoryStorage

    d = len(likelihood.prior.keys)
    tracker: dict = {"evaluations": 0, "replayed": 0, "calls": 0, "progress": progress}
    loglike = _StoredLogLike(likelihood, store, tracker)
    mcmc = VectorMCMC(
        lambda x: x, None, _priors(d), log_like_func=lambda *_: loglike
    )  # the model is the identity: the log-likelihood does the simulation
    order = [f"z{i}" for i in range(d)]
    kernel = VectorMCMCKernel(mcmc, param_order=order, rng=np.random.default_rng(seed))
    smc = MaxStepSampler(kernel, max_steps=budget.max_stages, show_progress_bar=False)
    smc._result = InMemoryStorage()  # never a storage context left open elsewhere
    tracker["info"] = lambda: {
        "evidence": getattr(likelihood, "evidence", ""),
        "phi": float(kernel.path.phi),
        "stage": len(smc._phi_sequence),
        "total": budget.max_stages,
        "evaluations": len(store.rows),
    }
    with warnings.catch_warnings():
        # a resampled cloud with repeated particles has a singular covariance; SMCPy
        # repairs it (nearest positive semi-definite matrix) and says so every time
        warnings.filterwarnings("ignore", message="Covariance matrix is not positive")
        steps, mll = smc.sample(
            num_particles=budget.particles,
            num_mcmc_samples=budget.mcmc_steps,
            target_ess=budget.target_ess,
        )
    stages = _stages(list(steps), budget)
    final = steps[-1]
    x = np.ascontiguousarray(np.asarray(final.params, dtype=float))
    rows = np.array([store[row.tobytes()] for row in x])
    return {
        "z": to_cube(x).tolist(),
        "log_like": rows[:, 0].tolist(),
        "blobs": rows[:, 1:].tolist(),
        "log_evidence": float(mll[-1]),
        "stages": stages,
        "smc_calls": tracker["calls"],
    }


def _stages(steps: list, budget: Budget) -> list[dict]:
    """Per tempering stage: exponent, ESS of the reweighted cloud before resampling (share
    of the particles), share of particles the Metropolis steps moved, distinct particles,
    the stage's log incremental weight."""
    out = []
    for t in range(1, len(steps)):
        prev, cur = steps[t - 1], steps[t]
        dphi = float(cur.attrs["phi"]) - float(prev.attrs["phi"])
        lw = np.log(np.ravel(prev.weights)) + dphi * np.asarray(prev.log_likes, dtype=float).ravel()
        lw = lw[np.isfinite(lw)]
        ess = math.exp(2 * _logsumexp(lw) - _logsumexp(2 * lw)) if lw.size else 0.0
        out.append(
            {
                "stage": t,
                "phi": float(cur.attrs["phi"]),
                "ess": ess / budget.particles,
                "moved": float(cur.attrs["mutation_ratio"]),
                "distinct": len(np.unique(np.asarray(cur.params, dtype=float), axis=0)),
                "log_increment": float(cur.attrs["total_unnorm_log_weight"]),
            }
        )
    return out


def _logsumexp(x: np.ndarray) -> float:
    from scipy.special import logsumexp

    return float(logsumexp(x))


def load_run(folder: str | Path) -> Run:
    """The finished run in ``folder`` (``state.json``)."""
    folder = Path(folder)
    path = folder / STATE
    if not path.is_file():
        raise ResumeError(f"{folder}: no {STATE}; the run has not finished (use --resume)")
    try:
        s = jsonio.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ResumeError(f"{path} is damaged ({exc}); start over with --force") from None
    keys = tuple(s["settings"]["keys"])
    names = tuple(s["settings"]["blob_names"])
    z = np.array(s["z"], dtype=float).reshape(-1, len(keys))
    blobs = np.array(s["blobs"], dtype=float).reshape(len(z), len(names))
    return Run(keys, names, z, np.array(s["log_like"], dtype=float), blobs,
               float(s["log_evidence"]), tuple(s["stages"]))  # fmt: skip


def diagnostics(run: Run) -> dict:
    """Whether to believe the run: log Z, the tempering schedule, ESS and moved share per
    stage, distinct particles at the end, and whether the stage cap forced the end."""
    st = run.stages
    ess = [s["ess"] for s in st]
    return {
        "sampler": "SMCPy MaxStepSampler: adaptive tempering, Metropolis random walk on the "
        "cloud's covariance (docs/evidence.md)",
        "particles": len(run.z),
        "stages": len(st),
        "log_evidence": run.log_evidence,
        "phi": [round(s["phi"], 6) for s in st],
        "ess": [round(e, 3) for e in ess],
        "moved": [round(s["moved"], 3) for s in st],
        "distinct_final": len(np.unique(run.z, axis=0)),
        "ess_min": float(min(ess)) if ess else math.nan,
        "moved_min": float(min(s["moved"] for s in st)) if st else math.nan,
    }


__all__ = [
    "BUDGETS",
    "Budget",
    "EvaluationStore",
    "ResumeError",
    "Run",
    "diagnostics",
    "load_run",
    "sample",
    "to_cube",
]
