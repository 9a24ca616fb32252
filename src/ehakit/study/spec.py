"""Study specifications: a Monte Carlo study or a parameter sweep, read from TOML.

A Monte Carlo spec::

    [montecarlo]
    name = "fast-light-robustness"
    controllers = ["esmobc"]            # registered names (ehakit.CONTROLLERS)
    scenarios = ["fast-light"]          # shipped names or TOML paths (relative to the spec)
    rig = "table1-low-leak"             # preset name or TOML path (default: the default rig)
    runs = 10000                        # sampled rigs; each runs every controller x scenario
    seed = 2023                         # master seed: all draws and noise seeds derive from it
    sampling = "lhs"                    # "random" (independent draws) or "lhs" (Latin hypercube)
    chunk_size = 100                    # sampled rigs per chunk (one task, one Parquet file)
    keep_worst = 3                      # runs replayed with full logs per controller x scenario
    worst_by = "Me_deg"                 # index that ranks them (diverged runs rank first)

    [parameters]
    "plant.beta" = { dist = "uniform", percent = 20 }
    "scenario.load_mass" = { dist = "uniform", low = 1.0, high = 21.0 }

A sweep spec has ``[sweep]`` instead, with the common keys (``name``, ``controllers``,
``scenarios``, ``rig``, ``seed``, ``chunk_size``) and one or two axes::

    [sweep.x]
    key = "controller.observer.omega"
    values = [60, 120, 240]             # or start = ..., stop = ..., num = ..., scale = "log"

``[parameters]`` in a sweep holds fixed values only. Every error names the file, the line
(found by searching the text, since ``tomllib`` gives none) and the table and key.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ehakit.control import Controller, make_controller
from ehakit.metrics import INDEXES
from ehakit.params.presets import DEFAULT_RIG, load_rig
from ehakit.params.rig import Rig
from ehakit.params.spec import ParameterError
from ehakit.scenario import Scenario, load_scenario
from ehakit.study.design import (
    DEFAULT_CHUNK,
    MAX_POINTS,
    MONTECARLO,
    SAMPLINGS,
    SCALES,
    SWEEP,
    Axis,
    Parameter,
    Study,
)
from ehakit.study.distributions import Fixed, parse_distribution
from ehakit.study.keys import ParamKey, base_object, field_meta, nominal, parse_key

_COMMON = {"name", "description", "controllers", "scenarios", "rig", "seed", "chunk_size"}
_TABLE_KEYS = {
    MONTECARLO: _COMMON | {"runs", "sampling", "keep_worst", "worst_by"},
    SWEEP: _COMMON | {"x", "y"},
}
_AXIS_KEYS = {"key", "values", "start", "stop", "num", "scale"}


# --------------------------------------------------------------------------- locating


class _Locator:
    """Line numbers of TOML keys, by scanning the text (tomllib reports none)."""

    _KEY = re.compile(
        r"""\s*((?:"[^"]*"|'[^']*'|[A-Za-z0-9_\-]+)"""
        r"""(?:\s*\.\s*(?:"[^"]*"|'[^']*'|[A-Za-z0-9_\-]+))*)\s*="""
    )
    _PART = re.compile(r""""([^"]*)"|'([^']*)'|([A-Za-z0-9_\-]+)""")
    _INNER = re.compile(r"([A-Za-z0-9_]+)\s*=")

    def __init__(self, text: str):
        self.lines: dict[str, int] = {}
        header: list[str] = []
        in_string = False
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0] if '"' not in raw and "'" not in raw else raw
            if raw.count('"""') % 2 == 1:
                in_string = not in_string
                if not in_string:
                    continue
            if in_string:
                continue
            stripped = line.strip()
            if stripped.startswith("["):
                inner = stripped.strip("[]").strip()
                header = self._parts(inner)
                self.lines.setdefault(".".join(header), number)
                continue
            match = self._KEY.match(line)
            if not match:
                continue
            path = ".".join([*header, *self._parts(match.group(1))])
            self.lines.setdefault(path, number)
            rest = line[match.end() :]
            if "{" in rest:
                for inner_key in self._INNER.findall(rest.split("{", 1)[1]):
                    self.lines.setdefault(f"{path}.{inner_key}", number)

    def _parts(self, text: str) -> list[str]:
        parts = []
        for a, b, c in self._PART.findall(text):
            parts.extend((a or b or c).split("."))
        return parts

    def line(self, path: str) -> int | None:
        """Line of ``path`` (dotted), or of its closest enclosing key or table."""
        parts = path.split(".")
        while parts:
            joined = ".".join(parts)
            if joined in self.lines:
                return self.lines[joined]
            parts.pop()
        return None


class _Context:
    """Formats errors as ``FILE:LINE: [table] key: message``."""

    def __init__(self, source: str, text: str):
        self.source = source
        self.locator = _Locator(text)

    def where(self, table: str, key: str = "") -> str:
        path = f"{table}.{key}" if key else table
        line = self.locator.line(path)
        place = f"{self.source}:{line}" if line else self.source
        shown = f"[{table}] {key}" if key else f"[{table}]"
        return f"{place}: {shown}"

    def error(self, table: str, key: str, message: str) -> ParameterError:
        """``FILE:LINE: [table] key: message``, or ``... key = value ...`` when the message
        starts with the value (``= 0 is out of range``)."""
        sep = " " if message.startswith("= ") else ": "
        return ParameterError(f"{self.where(table, key)}{sep}{message}")


# --------------------------------------------------------------------------- loading


def load_study(path: str | Path, kind: str | None = None) -> Study:
    """Read and validate a study spec; ``kind`` ("montecarlo"/"sweep") demands that table.

    Raises :class:`ParameterError` naming the file, line, table and key of the problem.
    """
    from ehakit.params.spec import read_text

    p = Path(path)
    text = read_text(p, "study spec")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: invalid TOML: {exc}") from None
    return parse_study(data, text=text, source=str(p), base_dir=p.parent, kind=kind)


def parse_study(
    data: dict,
    *,
    text: str = "",
    source: str = "<spec>",
    base_dir: Path | None = None,
    kind: str | None = None,
) -> Study:
    """Validate the parsed TOML ``data`` (``text`` is the file, for line numbers)."""
    ctx = _Context(source, text)
    base_dir = base_dir or Path.cwd()
    tables = [k for k in (MONTECARLO, SWEEP) if k in data]
    unknown = sorted(set(data) - {MONTECARLO, SWEEP, "parameters"})
    if unknown:
        raise ctx.error(
            unknown[0], "", "unknown table; a study has [montecarlo] or [sweep], and [parameters]"
        )
    if len(tables) != 1:
        raise ParameterError(f"{source}: a study spec needs exactly one [montecarlo] or [sweep]")
    found = tables[0]
    if kind is not None and found != kind:
        raise ctx.error(found, "", f"this is a {found} spec; run it with `ehakit {found}`")
    head = data[found]
    if not isinstance(head, dict):
        raise ctx.error(found, "", "must be a table")
    bad = sorted(set(head) - _TABLE_KEYS[found])
    if bad:
        raise ctx.error(
            found, bad[0], f"unknown key; known: {', '.join(sorted(_TABLE_KEYS[found]))}"
        )

    def get(key: str, default: Any = None, required: bool = False) -> Any:
        if key not in head:
            if required:
                raise ctx.error(found, key, "is required")
            return default
        return head[key]

    def integer(key: str, default: int | None, lo: int, hi: int) -> int:
        value = get(key, default, required=default is None)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ctx.error(found, key, f"must be a whole number, got {value!r}")
        if not lo <= value <= hi:
            raise ctx.error(found, key, f"= {value} is out of range; allowed [{lo}, {hi}]")
        return value

    name = get("name", Path(source).stem)
    description = get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise ctx.error(found, key, "must be a string")

    rig = _load_rig(get("rig", DEFAULT_RIG), base_dir, ctx, found)
    scenarios = tuple(_load_scenarios(get("scenarios", required=True), base_dir, ctx, found))
    controllers = tuple(_load_controllers(get("controllers", required=True), ctx, found))
    seed = integer("seed", 0, 0, 2**63 - 1)
    chunk_size = integer("chunk_size", DEFAULT_CHUNK, 1, 10**7)

    parameters = tuple(
        _load_parameters(data.get("parameters", {}), rig, scenarios, controllers, ctx)
    )
    common = dict(
        name=name,
        description=description,
        rig=rig,
        scenarios=scenarios,
        controllers=controllers,
        parameters=parameters,
        seed=seed,
        chunk_size=chunk_size,
        source=source,
    )
    if found == MONTECARLO:
        sampling = get("sampling", "random")
        if sampling not in SAMPLINGS:
            raise ctx.error(found, "sampling", f"= {sampling!r}; allowed: {', '.join(SAMPLINGS)}")
        worst_by = get("worst_by", "Me_deg")
        if worst_by not in INDEXES:
            raise ctx.error(found, "worst_by", f"= {worst_by!r}; allowed: {', '.join(INDEXES)}")
        study = Study(
            kind=MONTECARLO,
            runs=integer("runs", None, 1, MAX_POINTS),
            sampling=sampling,
            keep_worst=integer("keep_worst", 3, 0, 1000),
            worst_by=worst_by,
            **common,
        )
    else:
        for p in parameters:
            if not isinstance(p.dist, Fixed):
                raise ctx.error(
                    "parameters", p.key.text, "a sweep takes fixed values only in [parameters]"
                )
        axes = [_load_axis(get("x", required=True), "x", rig, scenarios, controllers, ctx)]
        if "y" in head:
            axes.append(_load_axis(head["y"], "y", rig, scenarios, controllers, ctx))
            if axes[0].key.text == axes[1].key.text:
                raise ctx.error(f"{SWEEP}.y", "key", "must differ from the x axis key")
        for axis in axes:
            if any(p.key.text == axis.key.text for p in parameters):
                raise ctx.error(
                    "parameters", axis.key.text, "is a sweep axis; remove it from [parameters]"
                )
        study = Study(kind=SWEEP, axes=tuple(axes), **common)
        if study.n_points > MAX_POINTS:
            raise ctx.error(SWEEP, "x", f"the grid has {study.n_points} points; too many")
    _check_memory(study, ctx, found)
    _check_first_points(study, ctx)
    return study


def _check_memory(study: Study, ctx: _Context, table: str) -> None:
    """Refuse a study whose sampling design or one chunk would exceed the memory limit.

    A Latin hypercube holds the whole design (about 24 bytes per point and parameter:
    draws and permutations); the summary reads every run's parameters and indexes (8 bytes
    each, twice); a chunk's result table about 8 bytes per column per run, three times
    over (rows, Arrow table, Parquet buffers).
    """
    from ehakit.sim.preflight import MEMORY_LIMIT

    gib = 2**30
    dims = len(study.random_parameters)
    if study.kind == MONTECARLO and study.sampling == "lhs":
        need = 24 * study.n_points * dims
        if need > MEMORY_LIMIT:
            raise ctx.error(
                table, "runs",
                f"= {study.runs}: a Latin hypercube of {dims} parameters would need "
                f"{need / gib:.1f} GiB (limit {MEMORY_LIMIT / gib:.0f} GiB); use "
                'sampling = "random" (drawn per run) or fewer runs',
            )  # fmt: skip
    total = study.n_points * study.runs_per_point
    need = total * 8 * (len(study.columns) + len(INDEXES) + 6) * 2
    if need > MEMORY_LIMIT:
        key = "runs" if study.kind == MONTECARLO else "x"
        raise ctx.error(
            table, key,
            f"the study has {total:,} runs; its summary reads every run's row and would need "
            f"{need / gib:.1f} GiB (limit {MEMORY_LIMIT / gib:.0f} GiB); split it into "
            "smaller studies",
        )  # fmt: skip
    rows = min(study.chunk_size, study.n_points) * study.runs_per_point
    need = rows * 8 * (len(study.columns) + 20) * 3
    if need > MEMORY_LIMIT:
        raise ctx.error(
            table, "chunk_size",
            f"= {study.chunk_size}: one chunk of {rows} runs would need {need / gib:.1f} GiB "
            f"(limit {MEMORY_LIMIT / gib:.0f} GiB); use a smaller chunk_size",
        )  # fmt: skip


def _load_rig(value: Any, base_dir: Path, ctx: _Context, table: str) -> Rig:
    if not isinstance(value, str):
        raise ctx.error(table, "rig", "must be a preset name or a TOML path")
    candidate = base_dir / value
    target = str(candidate) if value.endswith(".toml") and candidate.is_file() else value
    try:
        return load_rig(target)
    except ParameterError as exc:
        raise ctx.error(table, "rig", str(exc)) from None


def _load_scenarios(value: Any, base_dir: Path, ctx: _Context, table: str) -> list[Scenario]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ctx.error(table, "scenarios", "must be a non-empty list of scenario names")
    out = []
    for item in value:
        candidate = base_dir / item
        target = str(candidate) if item.endswith(".toml") and candidate.is_file() else item
        try:
            out.append(load_scenario(target))
        except ParameterError as exc:
            raise ctx.error(table, "scenarios", str(exc)) from None
    names = [s.name for s in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ctx.error(table, "scenarios", f"scenario {dup[0]!r} is listed twice")
    return out


def _load_controllers(value: Any, ctx: _Context, table: str) -> list[Controller]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ctx.error(table, "controllers", "must be a non-empty list of controller names")
    out = []
    for item in value:
        if ".py:" in item and not Path(item.rpartition(":")[0]).is_absolute():
            # A plug-in file is relative to the spec file, like the spec's other paths.
            item = str(Path(ctx.source).parent / item)
        try:
            out.append(make_controller(item))
        except ParameterError as exc:
            raise ctx.error(table, "controllers", str(exc)) from None
    names = [c.name for c in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ctx.error(table, "controllers", f"controller {dup[0]!r} is listed twice")
    return out


def _flatten(table: Any, prefix: str, ctx: _Context) -> dict[str, Any]:
    """``{"plant": {"beta": {...}}}`` and ``{"plant.beta": {...}}`` both to ``plant.beta``."""
    if not isinstance(table, dict):
        raise ctx.error("parameters", "", "must be a table of key = distribution")
    out: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict) and "dist" not in value:
            out.update(_flatten(value, f"{full}.", ctx))
        else:
            out[full] = value
    return out


def _targets(key: ParamKey, rig, scenarios, controllers) -> list[tuple[str, Any]]:
    """(label, base object) pairs that ``key`` changes, for range checks."""
    out = []
    for ctrl in controllers:
        if not key.applies_to(ctrl.name):
            continue
        for scen in scenarios:
            obj = base_object(key, rig, scen, ctrl)
            label = {"rig": "", "scenario": f" (scenario {scen.name})"}.get(
                key.target, f" (controller {ctrl.name})"
            )
            out.append((label, obj))
    unique: dict[int, tuple[str, Any]] = {}
    for label, obj in out:
        unique.setdefault(id(obj), (label, obj))
    return list(unique.values())


def _check_value(key: ParamKey, obj: Any, value: float) -> None:
    """Raise ParameterError if ``value`` is outside the declared range of ``key``'s field.

    Only the field's own declaration is checked here; rules between fields (such as
    ``eval_window <= duration``) are checked when runs are built.
    """
    meta = field_meta(key, obj)
    left = "(" if meta["lo_open"] else "["
    allowed = f"allowed {left}{meta['lo']:g}, {meta['hi']:g}] {meta['unit']}".rstrip()
    too_low = value <= meta["lo"] if meta["lo_open"] else value < meta["lo"]
    if too_low or value > meta["hi"]:
        raise ParameterError(f"{key.text} = {value:g} is out of range; {allowed}")
    if meta["integer"] and value != int(value):
        raise ParameterError(f"{key.text} = {value!r} must be a whole number")


def _load_parameters(table, rig, scenarios, controllers, ctx: _Context) -> list[Parameter]:
    out = []
    for text, raw in _flatten(table, "", ctx).items():
        try:
            key = parse_key(text, rig, list(scenarios), list(controllers))
        except ParameterError as exc:
            raise ctx.error("parameters", text, str(exc)) from None
        dist = parse_distribution(raw, ctx.where("parameters", text))
        for label, obj in _targets(key, rig, scenarios, controllers):
            meta = field_meta(key, obj)
            if meta.get("integer") and dist.kind not in ("fixed", "choice"):
                raise ctx.error(
                    "parameters",
                    text,
                    f"is a whole-number parameter; use dist = 'choice' or 'fixed', "
                    f"not {dist.kind!r}",
                )
            nom = nominal(key, obj)
            for value in dist.support(nom):
                try:
                    _check_value(key, obj, value)
                except ParameterError as exc:
                    raise ctx.error(
                        "parameters",
                        text,
                        f"dist = {dist.kind!r} reaches {value:g}{label}, which is not "
                        f"allowed: {exc}",
                    ) from None
        out.append(Parameter(key, dist))
    return out


def _load_axis(raw, name, rig, scenarios, controllers, ctx: _Context) -> Axis:
    table = f"{SWEEP}.{name}"
    if not isinstance(raw, dict):
        raise ctx.error(table, "", "must be a table with key and values (or start/stop/num)")
    bad = sorted(set(raw) - _AXIS_KEYS)
    if bad:
        raise ctx.error(table, bad[0], f"unknown key; known: {', '.join(sorted(_AXIS_KEYS))}")
    text = raw.get("key")
    if not isinstance(text, str):
        raise ctx.error(table, "key", "is required: the parameter key to sweep")
    try:
        key = parse_key(text, rig, list(scenarios), list(controllers))
    except ParameterError as exc:
        raise ctx.error(table, "key", str(exc)) from None
    scale = raw.get("scale", "linear")
    if scale not in SCALES:
        raise ctx.error(table, "scale", f"= {scale!r}; allowed: {', '.join(SCALES)}")
    if "values" in raw:
        if any(k in raw for k in ("start", "stop", "num")):
            raise ctx.error(table, "values", "give either values or start/stop/num, not both")
        values = raw["values"]
        if not isinstance(values, list) or not values:
            raise ctx.error(table, "values", "must be a non-empty list of numbers")
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ctx.error(table, "values", f"{v!r} is not a finite number")
        grid = [float(v) for v in values]
    else:
        missing = [k for k in ("start", "stop", "num") if k not in raw]
        if missing:
            raise ctx.error(table, missing[0], "is required (or give values = [...])")
        start, stop, num = raw["start"], raw["stop"], raw["num"]
        for k, v in (("start", start), ("stop", stop)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ctx.error(table, k, f"must be a finite number, got {v!r}")
        if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= 100_000:
            raise ctx.error(table, "num", f"must be a whole number in [1, 100000], got {num!r}")
        if num == 1 and start != stop:
            raise ctx.error(table, "num", "= 1 needs start == stop")
        if scale == "log":
            if start <= 0 or stop <= 0:
                raise ctx.error(table, "start", "a log axis needs positive start and stop")
            grid = list(np.geomspace(start, stop, num))
        else:
            grid = list(np.linspace(start, stop, num))
        grid = [float(v) for v in grid]
    if any(b <= a for a, b in itertools.pairwise(grid)):
        raise ctx.error(table, "values", "must be strictly increasing")
    if scale == "log" and grid[0] <= 0:
        raise ctx.error(table, "scale", "a log axis needs positive values")
    for label, obj in _targets(key, rig, scenarios, controllers):
        for v in (grid[0], grid[-1], *grid):
            try:
                _check_value(key, obj, v)
            except ParameterError as exc:
                raise ctx.error(table, "key", f"value {v:g}{label} is not allowed: {exc}") from None
    return Axis(key=key, values=tuple(grid), scale=scale)


def _check_first_points(study: Study, ctx: _Context) -> None:
    """Build and pack the first few runs, so errors that only a combination of values
    causes (e.g. ``eval_window > duration``, a start outside the actuator's range) show
    before any work starts."""
    from ehakit.study.runs import build_runs, check_runs

    try:
        check_runs(study, *build_runs(study, 0, min(study.n_points, 8)))
    except ParameterError as exc:
        raise ParameterError(f"{ctx.source}: {exc}") from None
