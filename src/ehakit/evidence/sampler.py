"""The posterior sampler: ``emcee``'s ensemble sampler on the batch engine, resumable.

Why emcee: the likelihood is a deterministic simulation with a stated error model, so an
ordinary likelihood exists and MCMC needs no ABC tolerance; emcee's affine-invariant
ensemble moves need no tuning, and with ``vectorize=True`` it hands all the walkers of a
half-step to one call, which is one :func:`~ehakit.sim.simulate_batch` per engine (lanes
full). Nested sampling (dynesty) would give the evidence too, but costs several times the
evaluations for a 13-parameter posterior; ABC-SMC (pyabc) discards the likelihood we have.

Moves, mixed at random each step:

- ``StretchMove`` (Goodman & Weare) and ``DEMove`` (differential evolution) on the whole
  cube: the discrete coordinates (delay, readings) move with them and are read by floor;
- :func:`reading_move`: a Metropolis move that redraws one baseline's gain reading
  uniformly among the other readings (symmetric, so its Hastings factor is 1). The
  likelihood's run cache makes it cheap: only that baseline's three runs are new.

The walkers start in a small ball around the best of ``init_factor × walkers`` prior
draws (emcee's advice; from the prior itself, 50 steps left 26 of 28 walkers stuck 20+
nats below the best one). So each posterior is the one around the best mode the prior
screen found; the reading move and DE proposals can leave it, but a short chain explores
other modes little (docs/evidence.md). Walkers still stuck after burn-in are dropped
(:func:`live_walkers`). The chain is written as it goes: every ``chunk`` steps
one Parquet file ``chunk-NNNNN.parquet`` (step, walker, cube coordinates, log posterior,
every blob of :class:`~ehakit.evidence.likelihood.Likelihood`), then ``state.json`` with
the walkers' last state *and the random state*, so ``--resume`` continues the very chain
an uninterrupted run would have drawn (tested) and a Ctrl-C loses at most one chunk.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ehakit import jsonio
from ehakit.evidence.ensemble import READING
from ehakit.evidence.likelihood import Likelihood

STATE = "state.json"
CHUNK = "chunk-{:05d}.parquet"
Z_PREFIX = "z:"
ProgressFn = Callable[[dict], None]


class ResumeError(ValueError):
    """A chain cannot be resumed as asked (other settings, damaged state)."""


@dataclass(frozen=True)
class Budget:
    """Sampler effort: ``walkers`` × ``steps`` (written every ``chunk`` steps), started in
    a ball of half-width ``ball`` (cube units) around the best of ``init_factor ×
    walkers`` prior draws; the first ``burn`` share of the steps is discarded."""

    name: str
    walkers: int
    steps: int
    chunk: int = 5
    init_factor: int = 4
    burn: float = 1 / 3
    ball: float = 0.03

    def __post_init__(self) -> None:
        if self.walkers < 4 or self.walkers % 2:
            raise ValueError(f"budget {self.name}: walkers must be even and >= 4")
        if self.steps < 1 or self.chunk < 1 or self.init_factor < 1:
            raise ValueError(f"budget {self.name}: steps, chunk and init_factor must be >= 1")
        if not 0 <= self.burn < 1:
            raise ValueError(f"budget {self.name}: burn must be in [0, 1)")
        if not 0 < self.ball <= 0.5:
            raise ValueError(f"budget {self.name}: ball must be in (0, 0.5]")

    @property
    def evaluations(self) -> int:
        """Rig evaluations the budget asks for (init draws plus one per walker per step;
        reading moves cost a third of one thanks to the cache, counted in full here)."""
        return self.walkers * (self.init_factor + 1 + self.steps)


BUDGETS = {
    "smoke": Budget("smoke", walkers=28, steps=1, chunk=1, init_factor=1),
    "quick": Budget("quick", walkers=28, steps=6, chunk=2, init_factor=1),
    "standard": Budget("standard", walkers=28, steps=36, chunk=4, init_factor=4),
    "full": Budget("full", walkers=56, steps=180, chunk=5, init_factor=4),
}


@dataclass(frozen=True)
class Chain:
    """A sampled chain: ``z`` (steps, walkers, d) cube coordinates, ``log_post`` and
    ``blobs`` (steps, walkers, B) named by ``blob_names``; ``keys`` name the coordinates."""

    keys: tuple[str, ...]
    blob_names: tuple[str, ...]
    z: np.ndarray
    log_post: np.ndarray
    blobs: np.ndarray
    accepted: np.ndarray

    @property
    def steps(self) -> int:
        return self.z.shape[0]

    def blob(self, name: str) -> np.ndarray:
        """One blob, shape (steps, walkers)."""
        return self.blobs[..., self.blob_names.index(name)]


def reading_move(prior, weight_indices: list[int] | None = None):
    """An emcee ``MHMove`` that redraws one baseline's reading per walker (symmetric)."""
    import emcee

    idx = weight_indices
    if idx is None:
        idx = [i for i, k in enumerate(prior.keys) if k.startswith(READING)]
    sizes = {i: len(prior.parameters[i].values) for i in idx}

    def propose(coords, random):
        new = coords.copy()
        for w in range(new.shape[0]):
            i = idx[random.randint(len(idx))]
            n = sizes[i]
            old = min(math.floor(new[w, i] * n), n - 1)
            pick = random.randint(n - 1)
            pick += pick >= old
            new[w, i] = (pick + random.rand()) / n
        return new, np.zeros(new.shape[0])

    return emcee.moves.MHMove(propose)


def _moves(prior):
    import emcee

    moves = [(emcee.moves.StretchMove(), 0.5), (emcee.moves.DEMove(), 0.3)]
    if any(k.startswith(READING) for k in prior.keys):
        moves.append((reading_move(prior), 0.2))
    return moves


def _jsonable_state(random_state) -> list:
    name, keys, pos, has_gauss, gauss = random_state
    return [name, np.asarray(keys).tolist(), int(pos), int(has_gauss), float(gauss)]


def _random_state(data: list):
    name, keys, pos, has_gauss, gauss = data
    return (name, np.array(keys, dtype=np.uint32), pos, has_gauss, gauss)


def _write_atomic(path: Path, text: str) -> None:
    from ehakit.outdir import write_text

    write_text(path, text)  # atomic; recorded by the output folder (ehakit.outdir)


def _write_chunk(folder: Path, index: int, first_step: int, chain: Chain) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    steps, walkers, _ = chain.z.shape
    cols: dict[str, np.ndarray] = {
        "step": np.repeat(np.arange(first_step, first_step + steps), walkers),
        "walker": np.tile(np.arange(walkers), steps),
        "log_post": chain.log_post.ravel(),
        "accepted": chain.accepted.ravel(),
    }
    for d, key in enumerate(chain.keys):
        cols[Z_PREFIX + key] = chain.z[..., d].ravel()
    for b, name in enumerate(chain.blob_names):
        cols[name] = chain.blobs[..., b].ravel()
    from ehakit.outdir import atomic_path

    with atomic_path(folder / CHUNK.format(index)) as tmp:  # recorded, then renamed
        pq.write_table(pa.table(cols), tmp)


def load_chain(folder: str | Path) -> Chain:
    """Every chunk of the chain in ``folder`` that ``state.json`` vouches for, in order."""
    import pyarrow.parquet as pq

    folder = Path(folder)
    state = _read_state(folder)
    keys, names = tuple(state["keys"]), tuple(state["blob_names"])
    steps, walkers = int(state["steps_done"]), int(state["walkers"])
    parts = []
    for i in range(int(state["chunks"])):
        parts.append(pq.read_table(folder / CHUNK.format(i)).to_pandas())
    if not parts:
        raise ResumeError(f"{folder}: the chain has no finished chunk yet")
    import pandas as pd

    df = pd.concat(parts, ignore_index=True).sort_values(["step", "walker"])
    df = df[df["step"] < steps]

    def grid(column: str) -> np.ndarray:
        return df[column].to_numpy(dtype=float).reshape(steps, walkers)

    z = np.stack([grid(Z_PREFIX + k) for k in keys], axis=-1)
    blobs = np.stack([grid(n) for n in names], axis=-1)
    return Chain(keys, names, z, grid("log_post"), blobs, grid("accepted").astype(bool))


def _read_state(folder: Path) -> dict:
    path = folder / STATE
    if not path.is_file():
        raise ResumeError(f"{folder}: no {STATE}; nothing to resume")
    try:
        return jsonio.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ResumeError(f"{path} is damaged ({exc}); start over with --force") from None


def settings_of(likelihood: Likelihood, budget: Budget, seed: int) -> dict:
    """What a resumed chain must share with the one in its folder."""
    return {
        "evidence": likelihood.evidence,
        "keys": list(likelihood.prior.keys),
        "blob_names": list(likelihood.blob_names),
        "cells": [(c.scenario, c.controller, c.index, c.paper) for c in likelihood.cells],
        "terms": [t.name for t in likelihood.terms],
        # the burn-in only selects samples afterwards: not a property of the chain
        "budget": {k: v for k, v in asdict(budget).items() if k != "burn"},
        "seed": int(seed),
    }


def sample(
    folder: str | Path,
    likelihood: Likelihood,
    budget: Budget,
    *,
    seed: int = 1,
    resume: bool = False,
    progress: ProgressFn | None = None,
) -> dict:
    """Run (or continue) the chain of ``likelihood`` into ``folder``; return its state.

    The state (``state.json``) holds the settings, the steps done, the walkers' last
    coordinates, log posteriors and blobs, emcee's random state, evaluations, runs and
    wall time so far.
    """
    import emcee
    from emcee.state import State

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    settings = settings_of(likelihood, budget, seed)
    d = len(likelihood.prior)
    if budget.walkers < 2 * d + 2:
        raise ValueError(
            f"budget {budget.name}: {budget.walkers} walkers for {d} parameters; emcee's "
            f"ensemble moves need at least {2 * d + 2}"
        )
    sampler = emcee.EnsembleSampler(
        budget.walkers, d, likelihood, vectorize=True, moves=_moves(likelihood.prior)
    )
    if resume and (folder / STATE).is_file():
        state = _read_state(folder)
        mine = {k: state.get(k) for k in settings}
        if isinstance(mine.get("budget"), dict):  # chains written before burn left it
            mine["budget"] = {k: v for k, v in mine["budget"].items() if k != "burn"}
        if json.loads(json.dumps(mine)) != json.loads(json.dumps(settings)):
            diff = [k for k in settings if json.dumps(mine[k]) != json.dumps(settings[k])]
            raise ResumeError(
                f"{folder} holds a chain with other settings ({', '.join(diff)}); "
                "use the same options, or --force to start over"
            )
        current = State(
            np.array(state["coords"]),
            log_prob=np.array(state["log_prob"], dtype=float),
            blobs=np.array(state["blobs"], dtype=float),
            random_state=_random_state(state["random_state"]),
        )
        likelihood.evaluations = int(state["evaluations"])
        likelihood.runs_simulated = int(state["runs"])
    else:
        started = time.perf_counter()
        rng = np.random.default_rng(seed)
        draws = likelihood.prior.draw(budget.walkers * budget.init_factor, rng)
        rows = likelihood(draws)
        best = int(np.argmax(np.nan_to_num(rows[:, 0], nan=-np.inf)))
        # emcee's advice: start the ensemble in a small ball around the best point found,
        # here the best prior draw (kept as walker 0), reflected into the cube.
        ball = draws[best] + rng.uniform(-budget.ball, budget.ball, (budget.walkers, d))
        ball = np.abs(ball)
        ball = np.where(ball >= 1.0, 2.0 - 1e-9 - ball, ball)
        ball[0] = draws[best]
        rows_ball = likelihood(ball[1:])
        start = np.random.RandomState(int(rng.integers(2**31)))
        current = State(
            ball,
            log_prob=np.concatenate([rows[best : best + 1, 0], rows_ball[:, 0]]),
            blobs=np.vstack([rows[best : best + 1, 1:], rows_ball[:, 1:]]),
            random_state=start.get_state(),
        )
        state = {
            **settings,
            "walkers": budget.walkers,
            "steps_done": 0,
            "chunks": 0,
            "wall_time_s": time.perf_counter() - started,
            "load": [],
        }
    while state["steps_done"] < budget.steps:
        started = time.perf_counter()
        n = min(budget.chunk, budget.steps - state["steps_done"])
        sampler.reset()
        before = np.array(current.coords)
        current = sampler.run_mcmc(current, n, store=True)
        prev = np.array(state.get("accepted_total", np.zeros(budget.walkers)), dtype=float)
        chain = Chain(
            likelihood.prior.keys,
            likelihood.blob_names,
            sampler.get_chain(),
            sampler.get_log_prob(),
            np.asarray(sampler.get_blobs(), dtype=float),
            _accepted_steps(sampler, before),
        )
        _write_chunk(folder, state["chunks"], state["steps_done"], chain)
        state.update(
            steps_done=state["steps_done"] + n,
            chunks=state["chunks"] + 1,
            coords=current.coords.tolist(),
            log_prob=[float(v) for v in current.log_prob],
            blobs=np.asarray(current.blobs, dtype=float).tolist(),
            random_state=_jsonable_state(current.random_state),
            evaluations=likelihood.evaluations,
            runs=likelihood.runs_simulated,
            wall_time_s=state["wall_time_s"] + time.perf_counter() - started,
            accepted_total=(prev + sampler.backend.accepted).tolist(),
            load=[*state.get("load", []), round(os.getloadavg()[0], 2)],
        )
        _write_atomic(folder / STATE, jsonio.dumps(state, indent=None))
        if progress is not None:
            progress(
                {
                    "evidence": likelihood.evidence,
                    "done": state["steps_done"],
                    "total": budget.steps,
                    "best": float(np.max(current.log_prob)),
                    "evaluations": likelihood.evaluations,
                }
            )
    return state


def _accepted_steps(sampler, before: np.ndarray) -> np.ndarray:
    """Per step and walker, whether its position changed (accepted a move); ``before``
    holds the walkers' coordinates before the first step."""
    chain = sampler.get_chain()
    previous = np.concatenate([before[None], chain[:-1]], axis=0)
    return np.any(chain != previous, axis=-1)


#: A walker whose typical log posterior after burn-in lies this far below the best
#: walker's is stuck (emcee's known failure mode: left behind where no proposal is
#: accepted) and its samples are not posterior samples.
STUCK_NATS = 20.0


def live_walkers(chain: Chain, budget: Budget) -> np.ndarray:
    """Which walkers are not stuck (:data:`STUCK_NATS`), from their log posteriors after
    the burn-in; a boolean per walker."""
    burn = int(budget.burn * chain.steps)
    lp = np.where(np.isfinite(chain.log_post[burn:]), chain.log_post[burn:], -1e300)
    typical = np.median(lp, axis=0)
    return typical >= typical.max() - STUCK_NATS


def _autocorr(x: np.ndarray) -> float:
    """emcee's integrated autocorrelation time of ``x`` (steps, walkers), over the walkers
    that move (a walker that never moved has no autocorrelation function)."""
    import emcee

    moving = np.ptp(x, axis=0) > 0
    if moving.sum() < 1 or x.shape[0] < 2:
        return math.nan
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore")  # short chains: emcee warns, the report says so
        try:
            return float(emcee.autocorr.integrated_time(x[:, moving], quiet=True, tol=0)[0])
        except Exception:  # emcee raises on degenerate input
            return math.nan


def diagnostics(chain: Chain, budget: Budget) -> dict:
    """Acceptance, stuck walkers, integrated autocorrelation time per coordinate (emcee's
    estimator over the live walkers after the burn-in) and the effective sample size."""
    burn = int(budget.burn * chain.steps)
    live = live_walkers(chain, budget)
    kept = chain.z[burn:][:, live]
    out: dict = {
        "sampler": "emcee EnsembleSampler (vectorize=True): stretch 0.5, DE 0.3, reading 0.2",
        "walkers": int(chain.z.shape[1]),
        "steps": int(chain.steps),
        "burn_in_steps": burn,
        "stuck_walkers": int((~live).sum()),
        "acceptance": float(np.mean(chain.accepted[1:])) if chain.steps > 1 else math.nan,
        "acceptance_live": (
            float(np.mean(chain.accepted[burn:][:, live])) if chain.steps > burn else math.nan
        ),
    }
    tau = {key: _autocorr(kept[:, :, d]) for d, key in enumerate(chain.keys)}
    tau["log_post"] = _autocorr(chain.log_post[burn:][:, live])
    out["autocorr_steps"] = tau
    finite = [t for t in tau.values() if math.isfinite(t) and t > 0]
    samples = kept.shape[0] * kept.shape[1]
    out["tau_max"] = max(finite) if finite else math.nan
    out["ess_min"] = samples / max(finite) if finite else math.nan
    out["samples_after_burn_in"] = int(samples)
    out["tau_reliable"] = bool(finite) and kept.shape[0] >= 50 * max(finite)
    return out


def posterior_samples(chain: Chain, budget: Budget) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(z, log_post, blobs)`` of every step after the burn-in of the live walkers
    (:func:`live_walkers`), flattened."""
    burn = int(budget.burn * chain.steps)
    live = live_walkers(chain, budget)
    d, b = chain.z.shape[-1], chain.blobs.shape[-1]
    return (
        chain.z[burn:][:, live].reshape(-1, d),
        chain.log_post[burn:][:, live].ravel(),
        chain.blobs[burn:][:, live].reshape(-1, b),
    )


__all__ = [
    "BUDGETS",
    "Budget",
    "Chain",
    "ResumeError",
    "diagnostics",
    "live_walkers",
    "load_chain",
    "posterior_samples",
    "reading_move",
    "sample",
]
