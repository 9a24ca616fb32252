"""Stored ensembles of posterior rigs: what the paper's evidence allows, as data.

An ensemble is a table of rigs drawn from a calibration's posterior (see
:mod:`ehakit.evidence`), shipped with the package so ``ehakit reproduce`` can report the
comparison over it without re-running the sampler. Each member is a base preset plus a few
changed rig values (dotted keys as ``--set`` takes them: ``plant.Ct``, ``sensor.noise_std``,
``timing.delay_samples``) and a *reading* of the paper's baseline gains per controller
(``controller.gain_units`` of PID, PIDVFF and STW: the paper does not state their units).

File format (Parquet, one row per member):

========================  ==============================================================
column                    meaning
========================  ==============================================================
``member``                the member's name (``m000``, ...); unique
``weight``                its weight in the ensemble (>= 0; normalised on load)
``log_posterior``         the log posterior density it was drawn at (NaN if unknown)
``plant.X`` / ...         a changed rig value, in the field's SI unit (one column a key)
``reading.NAME``          the gain reading of controller NAME (a ``gain_units`` value)
========================  ==============================================================

The schema metadata holds ``ehakit.ensemble`` = JSON of ``{"base": PRESET, "evidence":
NAME, "parameters": [...], "provenance": {...}}``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from ehakit.params.presets import readings_of
from ehakit.params.spec import ParameterError

#: Schema-metadata key of the ensemble's description.
META_KEY = b"ehakit.ensemble"
#: Column prefix of a gain reading.
READING = "reading."
#: Folder of the shipped ensembles, inside the package.
ENSEMBLE_DIR = "ensembles"


@dataclass(frozen=True)
class Member:
    """One rig of an ensemble.

    ``overrides`` are dotted rig keys and SI values applied to the ensemble's base preset;
    ``readings`` map a controller name to the ``gain_units`` its gains are read in.
    """

    name: str
    overrides: Mapping[str, float]
    readings: Mapping[str, str] = field(default_factory=dict)
    weight: float = 1.0
    log_posterior: float = math.nan

    def rig(self, base: str = "table1"):
        """The member's :class:`~ehakit.params.rig.Rig` (base preset plus its overrides)."""
        from ehakit.params.presets import load_rig

        start = load_rig(base)
        values = {k: _native(start, k, v) for k, v in self.overrides.items()}
        rig = start.with_overrides(values)
        return replace(rig, name=self.name, description=f"ensemble member {self.name}")


@dataclass(frozen=True)
class Ensemble:
    """A weighted set of rigs with the evidence that produced it."""

    members: tuple[Member, ...]
    base: str = "table1"
    evidence: str = ""
    parameters: tuple[str, ...] = ()
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = [m.name for m in self.members]
        if not names:
            raise ParameterError("an ensemble needs at least one member")
        if len(set(names)) != len(names):
            raise ParameterError("ensemble member names must be unique")
        bad = [m.name for m in self.members if not (m.weight >= 0 and math.isfinite(m.weight))]
        if bad:
            raise ParameterError(f"ensemble member {bad[0]}: weight must be finite and >= 0")
        if not sum(m.weight for m in self.members) > 0:
            raise ParameterError("ensemble weights sum to 0")

    @property
    def weights(self):
        """Normalised weights, in member order (a numpy array summing to 1)."""
        import numpy as np

        w = np.array([m.weight for m in self.members], dtype=float)
        return w / w.sum()

    def rigs(self) -> list:
        """Every member's rig, in order."""
        return [m.rig(self.base) for m in self.members]

    def member(self, name: str) -> Member:
        """The member called ``name``; raise naming the known ones."""
        for m in self.members:
            if m.name == name:
                return m
        raise ParameterError(
            f"no member {name!r} in the ensemble; known: {', '.join(m.name for m in self.members)}"
        )


def apply_readings(controller, readings: Mapping[str, str]):
    """``controller`` with its ``gain_units`` set to ``readings[controller.name]``.

    A controller that has no ``gain_units`` field, or no entry in ``readings``, is
    returned unchanged.
    """
    from ehakit.params.spec import replace_checked

    unit = readings.get(controller.name)
    if unit is None or not hasattr(controller, "gain_units"):
        return controller
    return replace_checked(controller, "controller.", gain_units=unit)


def save_ensemble(ensemble: Ensemble, path: str | Path) -> Path:
    """Write ``ensemble`` as Parquet (format in the module docstring); return the path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    keys = sorted({k for m in ensemble.members for k in m.overrides})
    controllers = sorted({c for m in ensemble.members for c in m.readings})
    for m in ensemble.members:
        missing = [k for k in keys if k not in m.overrides]
        missing += [READING + c for c in controllers if c not in m.readings]
        if missing:
            raise ParameterError(f"ensemble member {m.name} lacks {missing[0]}")
    columns: dict[str, list] = {
        "member": [m.name for m in ensemble.members],
        "weight": [float(m.weight) for m in ensemble.members],
        "log_posterior": [float(m.log_posterior) for m in ensemble.members],
    }
    for k in keys:
        columns[k] = [float(m.overrides[k]) for m in ensemble.members]
    for c in controllers:
        columns[READING + c] = [m.readings[c] for m in ensemble.members]
    meta = {
        "base": ensemble.base,
        "evidence": ensemble.evidence,
        "parameters": list(ensemble.parameters) or keys,
        "provenance": dict(ensemble.provenance),
    }
    table = pa.table(columns).replace_schema_metadata(
        {META_KEY: json.dumps(meta, allow_nan=False, default=str).encode()}
    )
    from ehakit.outdir import atomic_path

    out = Path(path)
    with atomic_path(out) as tmp:  # whole or not at all; recorded in an output folder
        pq.write_table(table, tmp)
    return out


def shipped_ensembles() -> list[str]:
    """Names of the ensembles shipped with the package."""
    folder = resources.files("ehakit") / ENSEMBLE_DIR
    if not folder.is_dir():
        return []
    return sorted(Path(str(p)).stem for p in folder.iterdir() if str(p).endswith(".parquet"))


def load_ensemble(name_or_path: str | Path) -> Ensemble:
    """Load a shipped ensemble by name (:func:`shipped_ensembles`) or a Parquet file by path.

    Raises :class:`~ehakit.params.spec.ParameterError` naming the file and what is wrong.
    """
    import pyarrow.parquet as pq

    text = str(name_or_path)
    path = Path(str(resources.files("ehakit") / ENSEMBLE_DIR / f"{text}.parquet"))
    if not path.is_file():
        path = Path(text)
    if not path.is_file():
        known = ", ".join(shipped_ensembles()) or "none"
        raise ParameterError(f"unknown ensemble {text!r}: not a shipped one ({known}), no file")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a file that is not Parquet
        raise ParameterError(f"ensemble {path}: not a readable Parquet file ({exc})") from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise ParameterError(f"ensemble {path}: no {META_KEY.decode()} metadata")
    meta = json.loads(raw)
    data = table.to_pydict()
    for need in ("member", "weight"):
        if need not in data:
            raise ParameterError(f"ensemble {path}: no column {need!r}")
    keys = [c for c in data if "." in c and not c.startswith(READING)]
    readers = [c for c in data if c.startswith(READING)]
    members = []
    for i, name in enumerate(data["member"]):
        overrides = {k: data[k][i] for k in keys}
        bad = [k for k, v in overrides.items() if v is None or not math.isfinite(v)]
        if bad:
            raise ParameterError(f"ensemble {path}: member {name}, column {bad[0]} is not finite")
        members.append(
            Member(
                name=str(name),
                overrides=overrides,
                readings={c[len(READING) :]: str(data[c][i]) for c in readers},
                weight=float(data["weight"][i]),
                log_posterior=float(data.get("log_posterior", [math.nan] * len(data["member"]))[i]),
            )
        )
    try:
        return Ensemble(
            members=tuple(members),
            base=str(meta.get("base", "table1")),
            evidence=str(meta.get("evidence", "")),
            parameters=tuple(meta.get("parameters", keys)),
            provenance=meta.get("provenance", {}),
        )
    except ParameterError as exc:
        raise ParameterError(f"ensemble {path}: {exc}") from None


def _native(rig, key: str, value: Any) -> Any:
    """``value`` as an ``int`` where the rig field ``key`` holds one (``delay_samples``,
    ``counts_per_rev``: Parquet stores every override as float64)."""
    section, _, name = key.partition(".")
    current = getattr(getattr(rig, section, None), name, None)
    if isinstance(current, int) and not isinstance(current, bool) and float(value).is_integer():
        return int(value)
    return value


__all__: Sequence[str] = (
    "Ensemble",
    "Member",
    "apply_readings",
    "load_ensemble",
    "readings_of",
    "save_ensemble",
    "shipped_ensembles",
)
