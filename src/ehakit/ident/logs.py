"""Reading and validating rig logs for identification.

Three formats, one :class:`Log`:

* ehakit's own CSV (``ehakit simulate --csv``, ``reproduce``'s ``logs/``): a header
  ``t [s],ref [rad],...,y [rad],u [rad/s],...,p1 [Pa abs],p2 [Pa abs],...``;
* the rig runtime's ``log.parquet`` (one file or a directory of chunk files), SI units,
  columns ``t, y, u`` and optionally ``p1, p2, ref, state, send_ms``; a log of ``ehakit
  run`` (integer ``state`` and tick ``k`` columns) keeps its armed ticks, and the ticks the
  loop skipped are filled in (:func:`_fill_skipped_ticks`); ``send_ms`` (when each
  command was handed to the hardware, after the tick's deadline) becomes the replay's
  actuation delay;
* any other CSV following the convention of docs/identification.md: a header row naming
  at least ``t`` [s], ``u`` (the command sent to the driver) and ``y`` (the measured angle),
  optionally ``p1``, ``p2`` (chamber pressures). A unit may follow a name in brackets
  (``y [deg]``); otherwise the ``--angle-unit``, ``--command-unit`` and ``--pressure-unit``
  options say it.

Everything is converted to SI (rad, rad/s, Pa abs). Every problem is a :class:`LogError`
that names the file and the row (data rows count from 1; CSV messages also give the line).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REQUIRED = ("t", "u", "y")
OPTIONAL = ("p1", "p2", "ref", "send_ms", "lateness_ms")
# Columns of the runtime's log that say when things happened, not what was measured.
TIMING = ("send_ms", "lateness_ms")
# A reading taken this share of a sample or more after its deadline (a late wake-up) is not
# used as a measurement of the state at the deadline.
LATE_READING = 0.1
P_ATM = 101325.0

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}
# Sample steps a log may have [s]: faster than 20 kHz or slower than 50 Hz is a wrong time
# unit (a time column in ms reads as 1 s steps, one in minutes of a 1-kHz log as 17 µs
# steps) or a log too coarse for the plant.
SAMPLE_TIME_RANGE = (5e-5, 0.05)
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
COMMAND_UNITS = {
    "rad/s": 1.0,
    "rpm": 2.0 * math.pi / 60.0,
    "deg/s": math.pi / 180.0,
}
PRESSURE_UNITS = {"pa": 1.0, "kpa": 1e3, "bar": 1e5, "mpa": 1e6}
# Sample intervals may differ from the median by this share (timestamp jitter).
DT_TOLERANCE = 0.05
# The runtime log's ``state`` code for an armed tick (ehakit.runtime.supervisor.ARMED), and
# the share of skipped ticks a runtime log may have filled in.
RUNTIME_ARMED = 1
MAX_SKIPPED_SHARE = 0.02


class LogError(ValueError):
    """A log cannot be used; the message names the file and, where it can, the row."""


@dataclass(frozen=True)
class Log:
    """One log in SI units: regular samples, the command and the measured angle.

    Attributes
    ----------
    source : str
        The file it came from (for messages and the report).
    t : ndarray
        Sample times [s], strictly increasing with a constant step (within 5 %).
    u : ndarray
        Command sent to the driver at each sample [rad/s], held until the next sample.
    y : ndarray
        Measured angle [rad].
    p1, p2 : ndarray or None
        Measured chamber pressures [Pa abs], if the log has them.
    ref : ndarray or None
        The reference [rad], if logged (shown in the report only).
    send : ndarray or None
        When each sample's command was handed to the hardware, after the sample's
        deadline [s] (``send_ms`` of ``ehakit run``); None if the log does not say.
    u_before : float or None
        The command in force before the first sample [rad/s] (a runtime log: the last
        command before arming); None: the first sample's.
    valid : ndarray or None
        Per sample: the reading is a measurement at the sample's time (False for a
        runtime log's filled-in ticks and readings taken late); None: all are.
    """

    source: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    p1: np.ndarray | None = None
    p2: np.ndarray | None = None
    ref: np.ndarray | None = None
    send: np.ndarray | None = None
    u_before: float | None = None
    valid: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.t)

    @property
    def sample_time(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        """Time covered [s]."""
        return float(self.t[-1] - self.t[0]) + self.sample_time

    @property
    def has_pressures(self) -> bool:
        """Both chamber pressures are measured."""
        return self.p1 is not None and self.p2 is not None

    def channels(self) -> np.ndarray:
        """Measured outputs as an (n, C) array: angle, then p1, p2 if measured."""
        cols = [self.y] + ([self.p1, self.p2] if self.has_pressures else [])
        return np.column_stack(cols)


@dataclass(frozen=True)
class Units:
    """Units of columns that carry none in their header (None: the SI default)."""

    angle: str | None = None
    command: str | None = None
    pressure: str | None = None
    time: str | None = None


_HEADER = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[([^\]]*)\])?\s*$")


def _scale(kind: str, unit: str, source: str, column: str) -> tuple[float, float]:
    """(factor, offset) turning a column in ``unit`` into SI: si = factor·x + offset."""
    text = unit.strip()
    if kind == "angle":
        table = ANGLE_UNITS
    elif kind == "command":
        table = COMMAND_UNITS
    elif kind == "time":
        table = TIME_UNITS
    else:
        low = text.lower().replace(" ", "")
        gauge = low.endswith(("g", "gauge")) and low not in PRESSURE_UNITS
        base = low.removesuffix("gauge").removesuffix("g") if gauge else low
        base = base.removesuffix("abs")
        if base in PRESSURE_UNITS:
            return PRESSURE_UNITS[base], (P_ATM if gauge else 0.0)
        raise LogError(
            f"{source}: column {column}: unknown pressure unit {unit!r}; use Pa, kPa, bar or "
            "MPa, absolute, or with a 'g' suffix for gauge (bar g)"
        )
    if text in table:
        return table[text], 0.0
    raise LogError(
        f"{source}: column {column}: unknown {kind} unit {unit!r}; use {', '.join(table)}"
    )


def _kind(column: str) -> str:
    return {
        "t": "time", "y": "angle", "ref": "angle", "u": "command", "p1": "pressure",
        "p2": "pressure",
    }[column]  # fmt: skip


def _unit_for(column: str, header_unit: str | None, units: Units, source: str) -> str:
    """The unit of a column: its header's, else the option's, else SI. A conflict is an error."""
    kind = _kind(column)
    option = {
        "time": units.time, "angle": units.angle, "command": units.command,
        "pressure": units.pressure,
    }[kind]  # fmt: skip
    si = {"time": "s", "angle": "rad", "command": "rad/s", "pressure": "Pa"}[kind]
    if header_unit is None:
        return option or si
    if option is not None and _canon(header_unit) != _canon(option):
        raise LogError(
            f"{source}: column {column} says its unit is [{header_unit}] but the option "
            f"says {option}; drop the option or fix the header"
        )
    return header_unit


def _canon(unit: str) -> str:
    return unit.lower().replace(" ", "").removesuffix("abs")


def _check_values(source: str, names: list[str], data: np.ndarray, lines: list[int] | None):
    """Refuse non-finite cells, naming the first bad row (and line)."""
    bad = ~np.isfinite(data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        where = f"row {row + 1}" + (f" (line {lines[row]})" if lines else "")
        raise LogError(
            f"{source}: {where}: column {names[col]} is empty, NaN or not a number; "
            "remove or repair the row"
        )


def _read_csv(path: Path) -> tuple[list[str], list[str | None], np.ndarray, list[int]]:
    """Header names, header units, the data and each data row's line number."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a text CSV file") from None
    rows, lines, sizes = [], [], []
    header: list[str] | None = None
    all_lines = text.splitlines()
    # A file cut while it was written or copied ends inside a row, without a line end.
    unterminated = bool(text) and not text.endswith(("\n", "\r"))
    for number, line in enumerate(all_lines, start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        cells = [c.strip() for c in stripped.split(",")]
        if header is None:
            header = cells
            continue
        last = unterminated and number == len(all_lines)
        if len(cells) != len(header):
            cut = ": the file ends inside this row (truncated?)" if last else ""
            raise LogError(
                f"{path}: row {len(rows) + 1} (line {number}) has {len(cells)} fields, the "
                f"header has {len(header)}{cut}"
            )
        if last and len(sizes) >= 20 and len(cells[-1]) < np.percentile(sizes[-1000:], 5):
            raise LogError(
                f"{path}: row {len(rows) + 1} (line {number}), column {header[-1]}: the "
                f"file ends inside this row (no line end, and {cells[-1]!r} is shorter "
                "than 95 % of the values above it in that column): truncated? Remove the "
                "row or copy the file again (if the row is complete, end it with a line "
                "break)"
            )
        rows.append(cells)
        lines.append(number)
        sizes.append(len(cells[-1]))
    if header is None:
        raise LogError(f"{path}: empty file (no header row)")
    names, units = [], []
    for cell in header:
        m = _HEADER.match(cell)
        if not m:
            raise LogError(f"{path}: header cell {cell!r} is not NAME or NAME [unit]")
        names.append(m.group(1).lower())
        units.append(m.group(2))
    data = np.full((len(rows), len(names)), np.nan)
    for i, cells in enumerate(rows):
        for j, cell in enumerate(cells):
            try:
                data[i, j] = float(cell) if cell else math.nan
            except ValueError:
                data[i, j] = math.nan
    return names, units, data, lines


def _read_parquet(path: Path):
    """Columns of a parquet file or a directory of chunk files, in file order: names,
    units (None), data, lines (None), the command before the first row kept and which rows
    are measurements (None if the log does not say)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.dataset as ds

    try:
        table = ds.dataset(str(path), format="parquet").to_table()
    except (pa.ArrowInvalid, OSError) as exc:
        raise LogError(f"{path}: cannot read as parquet: {exc}") from None
    names = [n.lower() for n in table.column_names]
    if "state" in names:
        state = table.column(table.column_names[names.index("state")])
        if pa.types.is_string(state.type) or pa.types.is_large_string(state.type):
            running = pc.equal(pc.utf8_lower(state), "running")
            if pc.any(running).as_py():
                table = table.filter(running)
    runtime = (
        "k" in names
        and "state" in names
        and pa.types.is_integer(table.column(table.column_names[names.index("state")]).type)
    )
    u_before = None
    if runtime:  # ehakit run's log: keep the ticks the controller was armed
        state = table.column(table.column_names[names.index("state")])
        armed = pc.equal(state, RUNTIME_ARMED)
        first = pc.index(armed, True).as_py()
        if first is None or first < 0:
            raise LogError(f"{path}: no armed ticks (state = 1): nothing was commanded")
        if first > 0 and "u" in names:  # the neutral the supervisor held before arming
            u_before = table.column(table.column_names[names.index("u")])[first - 1].as_py()
        table = table.filter(armed)
    wanted = [n for n in (*REQUIRED, *OPTIONAL) if n in names]
    cols = []
    for n in wanted:
        col = table.column(table.column_names[names.index(n)])
        try:
            cols.append(col.to_numpy(zero_copy_only=False).astype(float))
        except (TypeError, ValueError, pa.ArrowInvalid):
            raise LogError(f"{path}: column {n} is not numeric") from None
    data = np.column_stack(cols) if cols else np.zeros((table.num_rows, 0))
    valid = None
    if runtime and "t" in wanted:
        k = table.column(table.column_names[names.index("k")]).to_numpy().astype(np.int64)
        data, valid = _fill_skipped_ticks(path, k, wanted, data)
    return wanted, [None] * len(wanted), data, None, u_before, valid


def _fill_skipped_ticks(path: Path, k: np.ndarray, names: list[str], data: np.ndarray):
    """Put a runtime log back on its tick grid. A tick the loop skipped (a missed deadline)
    sent no command, so the rig held the previous one: ``u`` repeats it. The angle and
    pressures of a skipped tick, or of a tick whose reading did not arrive (logged as
    null), are interpolated linearly between their neighbours. More than
    :data:`MAX_SKIPPED_SHARE` of the ticks filled in is refused: the log then says more
    about the computer and the link than about the rig.

    Returns the data on the grid and which rows were read (False: filled in)."""
    if k.size < 2 or np.any(np.diff(k) <= 0):
        return data, None  # _check_time names the offending row
    grid = np.arange(k[0], k[-1] + 1)
    measured = [j for j, n in enumerate(names) if n not in ("t", "u", "ref", *TIMING)]
    unread = np.zeros(k.size, bool)
    for j in measured:
        unread |= ~np.isfinite(data[:, j])
    filled = grid.size - k.size + int(unread.sum())
    if filled == 0:
        return data, None
    if filled > MAX_SKIPPED_SHARE * grid.size:
        raise LogError(
            f"{path}: {filled} of {grid.size} ticks were skipped or have no reading; at "
            f"most {MAX_SKIPPED_SHARE:.0%} can be filled in. Record the log with fewer misses"
        )
    good = ~unread
    if good.sum() < 2:
        return data, None
    it = names.index("t")
    ts = float(np.median(np.diff(data[:, it]) / np.diff(k)))
    out = np.empty((grid.size, data.shape[1]))
    held = np.searchsorted(k, grid, side="right") - 1  # last tick at or before each grid tick
    for j, name in enumerate(names):
        if name == "t":
            out[:, j] = data[0, it] + (grid - k[0]) * ts
        elif name == "u":  # no command on a skipped tick: the last one held
            out[:, j] = data[held, j]
        elif name in TIMING:  # nothing was sent or read on a skipped tick
            out[:, j] = np.nan
            out[k - k[0], j] = data[:, j]
        else:
            ok = good & np.isfinite(data[:, j])
            out[:, j] = np.interp(grid, k[ok], data[ok, j])
    read = np.zeros(grid.size, dtype=bool)
    read[k[good] - k[0]] = True
    return out, read


def read_log(path: str | Path, units: Units | None = None, min_samples: int = 20) -> Log:
    """Read and validate one log (CSV, parquet file or parquet directory).

    Raises
    ------
    LogError
        Missing file or columns, a non-numeric or NaN cell, time that does not increase or
        is irregular, fewer than ``min_samples`` rows. The message names the file and row.
    """
    units = units or Units()
    p = Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such file or directory")
    is_parquet = p.is_dir() or p.suffix.lower() in (".parquet", ".pq")
    if is_parquet:
        names, header_units, data, lines, u_before, valid = _read_parquet(p)
    else:
        (names, header_units, data, lines), u_before, valid = _read_csv(p), None, None
    source = str(p)
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise LogError(
            f"{source}: missing column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)}; a log needs t [s], u (command) and y (angle), "
            f"optionally p1, p2 (found: {', '.join(names) or 'none'})"
        )
    if ("p1" in names) != ("p2" in names):
        have = "p1" if "p1" in names else "p2"
        raise LogError(f"{source}: column {have} without its partner; give both p1 and p2")
    if len(data) < min_samples:
        raise LogError(f"{source}: {len(data)} rows; a log needs at least {min_samples}")
    keep = [names.index(c) for c in (*REQUIRED, *OPTIONAL) if c in names and c not in TIMING]
    used = [names[i] for i in keep]
    _check_values(source, used, data[:, keep], lines)
    columns: dict[str, np.ndarray] = {}
    for i in keep:
        name = names[i]
        unit = _unit_for(name, header_units[i], units, source)
        factor, offset = _scale(_kind(name), unit, source, name)
        columns[name] = data[:, i] * factor + offset
    _check_time(source, columns["t"], lines)
    if "lateness_ms" in names:
        late = data[:, names.index("lateness_ms")] * 1e-3
        late_read = np.nan_to_num(late, nan=0.0) >= LATE_READING * float(
            np.median(np.diff(columns["t"]))
        )
        valid = (np.ones(len(late), dtype=bool) if valid is None else valid) & ~late_read
    return Log(
        source=source,
        t=columns["t"],
        u=columns["u"],
        y=columns["y"],
        p1=columns.get("p1"),
        p2=columns.get("p2"),
        ref=columns.get("ref"),
        send=_send_delay(data[:, names.index("send_ms")]) if "send_ms" in names else None,
        u_before=u_before,
        valid=valid,
    )


def _send_delay(send_ms: np.ndarray) -> np.ndarray:
    """``send_ms`` [ms] -> [s], at least 0; a tick without a value gets the median."""
    ok = np.isfinite(send_ms)
    fill = float(np.median(send_ms[ok])) if ok.any() else 0.0
    return np.maximum(np.where(ok, send_ms, fill), 0.0) * 1e-3


def _check_time(source: str, t: np.ndarray, lines: list[int] | None) -> None:
    """Time must increase with a constant step (the replay holds each command one step)."""

    def where(i: int) -> str:
        return f"row {i + 1}" + (f" (line {lines[i]})" if lines else "")

    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise LogError(
            f"{source}: {where(i)}: time does not increase (t = {t[i]:.9g} s after "
            f"{t[i - 1]:.9g} s)"
        )
    step = float(np.median(dt))
    lo, hi = SAMPLE_TIME_RANGE
    if not lo <= step <= hi:
        hint = (
            " (a time column in ms or µs? give t in seconds, or its unit: t [ms] in the "
            "header or --time-unit ms)" if step > hi else
            " (a time column in minutes or hours? give t in seconds)"
        )  # fmt: skip
        raise LogError(
            f"{source}: column t, rows 1-{len(t)}: the time step is {step:.6g} s, outside "
            f"the {lo:g}-{hi:g} s a log of this plant can have{hint}"
        )
    off = np.flatnonzero(np.abs(dt - step) > DT_TOLERANCE * step)
    if off.size:
        i = int(off[0]) + 1
        raise LogError(
            f"{source}: {where(i)}: irregular time step {dt[i - 1]:.6g} s (the log's step "
            f"is {step:.6g} s; allowed ±{DT_TOLERANCE:.0%}): split the log at gaps or "
            "resample it"
        )


def check_plausible(log: Log, rig, margin: float = 3.0) -> None:
    """Refuse angles a rig could not produce: the wrong angle unit is the usual cause.

    The angle must stay inside the actuator's travel (set by V01, V02 and Da), and may not
    move between two samples by more than ``margin`` times the speed the pump can drive
    (pump_speed_max·Dp/Da) plus two encoder counts.
    """
    plant, sensor = rig.plant, rig.sensor
    lo = -plant.V01 / plant.Da
    hi = plant.V02 / plant.Da
    out = np.flatnonzero((log.y <= lo) | (log.y >= hi))
    if out.size:
        i = int(out[0])
        raise LogError(
            f"{log.source}: row {i + 1}: angle {log.y[i]:.6g} rad is outside the actuator's "
            f"travel ({lo:.3g}, {hi:.3g}) rad; is the angle unit right (--angle-unit)?"
        )
    quantum = 2 * math.pi / sensor.counts_per_rev if sensor.counts_per_rev > 0 else 0.0
    speed = plant.pump_speed_max * plant.Dp / plant.Da
    limit = margin * speed * log.sample_time + 2 * quantum
    jumps = np.flatnonzero(np.abs(np.diff(log.y)) > limit)
    if jumps.size:
        i = int(jumps[0]) + 1
        raise LogError(
            f"{log.source}: row {i + 1}: the angle jumps by {log.y[i] - log.y[i - 1]:.6g} rad "
            f"in one sample, more than the rig can move ({limit:.3g} rad: {margin:g}x the pump's "
            f"top speed {speed:.3g} rad/s plus 2 encoder counts); check --angle-unit and "
            "the encoder wiring"
        )


# A log must move the actuator by at least this many encoder counts to say anything.
MIN_SPAN_COUNTS = 20
# The command and the angle's rate correlate positively on an EHA (pump flow moves the
# shaft); below this the command's sign is taken to be reversed.
SIGN_CORRELATION = -0.3


def check_excitation(log: Log, rig) -> None:
    """Refuse a log that cannot inform any parameter, naming the column and the reason:
    a constant command, an angle that hardly moves, or a command whose sign is reversed
    against the angle (the angle falls while the pump pushes it up)."""
    n = log.n
    if float(np.ptp(log.u)) == 0.0:
        raise LogError(
            f"{log.source}: column u, rows 1-{n}: the command is constant "
            f"({log.u[0]:.6g} rad/s) over the whole log: nothing excites the plant, so the "
            "log cannot tell its parameters (no excitation). Record an experiment "
            "(ehakit excite) under your controller"
        )
    counts = rig.sensor.counts_per_rev
    quantum = 2 * math.pi / counts if counts > 0 else 1e-6
    span = float(np.ptp(log.y))
    if span < MIN_SPAN_COUNTS * quantum:
        raise LogError(
            f"{log.source}: column y, rows 1-{n}: the angle spans {span / quantum:.3g} "
            f"encoder counts ({span:.3g} rad) over the whole log, fewer than "
            f"{MIN_SPAN_COUNTS}: the actuator hardly moved, so the log cannot tell the "
            "plant's parameters (no excitation). Record an experiment (ehakit excite)"
        )
    rho = command_rate_correlation(log)
    if rho < SIGN_CORRELATION:
        raise LogError(
            f"{log.source}: column u, rows 1-{n}: the command and the angle's rate are "
            f"anti-correlated (correlation {rho:.2f} over 0.2-s windows): on an EHA a "
            "positive command drives "
            "the angle up, so u's sign (or the encoder's direction) is reversed; negate "
            "the column u (or y)"
        )


def command_rate_correlation(log: Log, window_s: float = 0.2) -> float:
    """Correlation of the command's mean with the angle's mean rate over consecutive
    windows of ``window_s`` (0 for a log shorter than 10 windows).

    Over 0.2 s the pump's flow decides where the shaft goes, whatever the controller:
    measured on 36 closed-loop logs (PID, ESMOBC, STW; four rigs; slow, fast and multisine
    references) it was -0.01 (ESMOBC on the fitted twin, in a limit cycle at the pump
    limit) to 1.0, and -0.84 for a reversed command; sample by sample a relay command
    (ESMOBC) can anti-correlate (-0.7) with a rising shaft.
    """
    w = max(1, round(window_s / log.sample_time))
    m = (log.n - 1) // w
    if m < 10:
        return 0.0
    y = log.y[: m * w + 1]
    rate = y[w::w] - y[:-1:w]
    u = log.u[: m * w].reshape(m, w).mean(axis=1)
    a, b = u - u.mean(), rate - rate.mean()
    den = math.sqrt(float(np.dot(a, a)) * float(np.dot(b, b)))
    return float(np.dot(a, b)) / den if den > 0 else 0.0
