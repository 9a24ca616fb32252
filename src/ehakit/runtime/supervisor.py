"""The safety supervisor: a small explicit state machine between the controller and the rig.

States: DISARMED (start; pump neutral), ARMED (the controller's command passes, limited),
FAULTED (latched; pump neutral). Transitions:

    DISARMED --arm (no active fault)--> ARMED      ARMED --stop--> DISARMED
    any --fault--> FAULTED                         FAULTED --reset (no active fault)--> DISARMED

A fault commands the neutral (pump stopped, so the pilot-operated checks V1/V2 hold the
load) in the same tick it is detected. Arming re-initialises the controller from the
current measurement (the caller does that when :meth:`arm` returns True) and the slew
limit starts from the neutral, so the first armed command is at most slew·Ts: bumpless.

Faults: the link silent for ``link_timeout`` (counted in the loop's reads: one per tick
when on time, so a late loop is not mistaken for a dead link; a backstop faults after
:data:`LINK_BACKSTOP` timeouts of grid time however few reads that was);
``max_overruns`` consecutive overrun ticks (executed ticks that finished after the next
deadline, or whose reading came late because the rig's I/O overran: counted per tick as
OROCOS does, so one long stall counts once and a systematically slow tick trips it);
the encoder reporting an error, frozen (its sample counter repeats ``frozen_ticks``
times) or jumping (more than ``max_rate`` allows over the time between the readings plus
2 samples, as either may be that old, plus ``jump_slack``); a non-finite command; the angle
outside the soft limits; a measured chamber pressure above ``pressure_max``. Inside the
soft-limit ``margin`` only commands that move the actuator inward pass.

This is an operational layer: an emergency stop must be hardware (a stop category 0/1
circuit that cuts the motor driver), see docs/protocol.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from ehakit.runtime.protocol import ENCODER_ERROR

DISARMED, ARMED, FAULTED = 0, 1, 2
STATE_NAMES = ("DISARMED", "ARMED", "FAULTED")
NEUTRAL = 0.0
# A loop that runs late reads less often; the link also faults after this many link
# timeouts of grid time without a reading, however few reads that was.
LINK_BACKSTOP = 5

FAULT_KINDS = (
    "link_silent",
    "overrun",
    "encoder_error",
    "encoder_frozen",
    "encoder_jump",
    "command_invalid",
    "angle_limit",
    "pressure_limit",
)


class Reading(NamedTuple):
    """One tick's measurement from the rig.

    ``angle`` [rad]; ``p1``/``p2`` [Pa abs] (NaN if not measured); ``encoder_seq`` the
    encoder's own sample counter; ``flags`` protocol MEASUREMENT flags; ``late`` True if
    the reading answers an earlier tick's read (the rig's I/O overran its period).
    """

    angle: float
    p1: float
    p2: float
    encoder_seq: int
    flags: int
    late: bool


class Fault(NamedTuple):
    """A latched fault: grid time ``t`` [s] since the run started, its kind and detail."""

    t: float
    kind: str
    detail: str


@dataclass(frozen=True)
class Limits:
    """What the supervisor enforces. Angles in rad, speeds in rad/s, pressure in Pa abs."""

    u_max: float
    slew: float  # |Δu| per tick <= slew·Ts [rad/s²]
    angle_lo: float = -math.inf
    angle_hi: float = math.inf
    margin: float = 0.0
    pressure_max: float = math.inf
    link_timeout: float = 0.02  # [s]
    max_overruns: int = 5
    frozen_ticks: int = 3
    max_rate: float = math.inf  # largest plausible |dθ/dt| [rad/s] (encoder jump above it)
    jump_slack: float = 0.0  # allowance on top of max_rate·Δt, e.g. 2 encoder counts [rad]

    def __post_init__(self) -> None:
        checks = {
            "u_max": self.u_max > 0,
            "slew": self.slew > 0,
            "margin": self.margin >= 0,
            "link_timeout": self.link_timeout > 0,
            "pressure_max": self.pressure_max > 0,  # NaN would switch the pressure trip off
            "max_overruns": self.max_overruns >= 1,
            "frozen_ticks": self.frozen_ticks >= 1,
            "max_rate": self.max_rate > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"supervisor limit {name} = {getattr(self, name)!r} is invalid")
        if not self.angle_lo + 2 * self.margin < self.angle_hi:
            raise ValueError(
                f"soft angle limits [{math.degrees(self.angle_lo):.3g}, "
                f"{math.degrees(self.angle_hi):.3g}] deg leave no room inside a margin of "
                f"{math.degrees(self.margin):.3g} deg"
            )


#: Margin of the default pressure limit over the relief valves' highest pressure.
PRESSURE_MARGIN = 0.10


def relief_pressure(plant) -> float:
    """The highest chamber pressure [Pa abs] working relief valves V3/V4 let the pump
    build: where a relief valve passes the pump's full flow Dp·n_max, and at least its
    fully open pressure p_tank + relief_setting + relief_override.

    Turbulent orifice law Q = Cd·A·sqrt(2·dp/ρ) at the full-open area (the laminar
    transition ``p_critical`` is far below relief pressures).
    """
    q_pump = plant.Dp * plant.pump_speed_max
    dp_pass = 0.5 * plant.rho * (q_pump / (plant.Cd * plant.relief_area)) ** 2
    return plant.p_tank + max(plant.relief_setting + plant.relief_override, dp_pass)


def default_pressure_limit(plant) -> float:
    """The supervisor's pressure limit [Pa abs] unless the user sets one: the relief
    valves' highest pressure (:func:`relief_pressure`) plus :data:`PRESSURE_MARGIN` of it
    above tank (for pressure spikes and sensor error).

    The relief valves are the rig's pressure limit; the supervisor backs them up. A
    controller that drives the pump against a working relief valve does not trip it;
    a pressure above it means a relief valve failed or is set higher than the rig file
    says (or the sensor is wrong). To keep a controller off the relief valves, set a
    lower limit (``ehakit run --pressure-limit``).
    """
    top = relief_pressure(plant)
    return top + PRESSURE_MARGIN * (top - plant.p_tank)


def rig_limits(
    rig,
    u_limit: float,
    *,
    slew: float = 1e6,
    angle_limits: tuple[float, float] | None = None,
    angle_margin: float = math.radians(5.0),
    pressure_limit: float | None = None,
    link_timeout: float = 0.02,
    max_overruns: int = 5,
) -> Limits:
    """The supervisor's limits for ``rig`` (a :class:`~ehakit.params.Rig`) and a
    controller limited to ``u_limit`` [rad/s]; the defaults are ``ehakit run``'s.

    Soft angle limits [rad] default to the actuator's stroke less 10 % at each end; the
    pressure limit [Pa abs] to :func:`default_pressure_limit`; the encoder-jump bound to
    3 × the pump's top speed Dp·n_max/Da plus 3 encoder counts.
    """
    from ehakit.plant import stroke

    plant = rig.plant
    if angle_limits is None:
        lo, hi = stroke(plant)
        span = hi - lo
        angle_limits = (lo + 0.1 * span, hi - 0.1 * span)
    return Limits(
        u_max=min(u_limit, plant.pump_speed_max),
        slew=slew,
        angle_lo=angle_limits[0],
        angle_hi=angle_limits[1],
        margin=angle_margin,
        pressure_max=default_pressure_limit(plant) if pressure_limit is None else pressure_limit,
        link_timeout=link_timeout,
        max_overruns=max_overruns,
        max_rate=3.0 * plant.Dp * plant.pump_speed_max / plant.Da,
        jump_slack=3 * 2 * math.pi / max(rig.sensor.counts_per_rev, 1),
    )


def _ticks(seconds: float, sample_time: float) -> int:
    """Whole ticks in ``seconds`` (at least 1; a huge number for an infinite time)."""
    if not math.isfinite(seconds):
        return 1 << 62
    return max(1, round(seconds / sample_time))


class Supervisor:
    """Per-tick safety logic. Call :meth:`observe`, then operator events, then :meth:`command`.

    ``sample_time`` [s] is the tick period. Ticks are grid indices (skipped ticks count),
    so every time-based rule is exact in grid time.
    """

    def __init__(self, limits: Limits, sample_time: float):
        self.limits = limits
        self.ts = sample_time
        self.state = DISARMED
        self.faults: list[Fault] = []
        self.active: dict[str, str] = {}
        self.u_last = NEUTRAL
        self.healthy_ticks = 0  # consecutive ticks with an on-time reading
        self._link_ticks = _ticks(limits.link_timeout, sample_time)
        self._backstop_ticks = _ticks(LINK_BACKSTOP * limits.link_timeout, sample_time)
        self._reads_without = 0
        self._late_io = 0
        self._last_reading_k: int | None = None
        self._last_angle = math.nan
        self._last_seq: int | None = None
        self._same_seq = 0
        self._overruns = 0
        self._k = 0
        self._connect_k: int | None = None

    # -- events ---------------------------------------------------------------------------

    def expect_link_within(self, seconds: float) -> None:
        """Before the first reading, the link counts as silent only after ``seconds``."""
        self._connect_k = _ticks(seconds, self.ts)

    def observe(self, k: int, reading: Reading | None, skipped: int = 0) -> None:
        """Check tick ``k``'s reading (None: nothing valid arrived); ``skipped`` deadlines
        were missed before this tick. Latches every fault found."""
        lim = self.limits
        self._k = k
        found: dict[str, str] = {}
        late_io = reading is not None and reading.late
        if self._last_reading_k is None and reading is None:
            self._overruns = 0  # not yet connected: only the connect timeout applies
        elif skipped or late_io:
            self._overruns += 1
            self._late_io += late_io
        else:
            self._overruns = self._late_io = 0
        if self._overruns >= lim.max_overruns:
            found["overrun"] = (
                f"{self._overruns} consecutive ticks overran their period (limit "
                f"{lim.max_overruns}); in {self._late_io} of them the rig's reply came after "
                f"the tick's deadline; {skipped} deadline(s) missed before this one"
            )
        if reading is None:
            self.healthy_ticks = 0
            self._reads_without += 1
            last = self._last_reading_k
            if last is None:
                if self._connect_k is not None and k >= self._connect_k:
                    found["link_silent"] = (
                        f"no valid reading from the rig in the first {k * self.ts:.1f} s"
                    )
            elif self._reads_without >= self._link_ticks or k - last >= self._backstop_ticks:
                found["link_silent"] = (
                    f"no valid reading in {self._reads_without} reads, "
                    f"{(k - last) * self.ts * 1e3:.1f} ms (limit {lim.link_timeout * 1e3:.1f} ms;"
                    f" last at t = {last * self.ts:.3f} s)"
                )
        else:
            self._reads_without = 0
            self.healthy_ticks = 0 if late_io else self.healthy_ticks + 1
            y = reading.angle
            if reading.flags & ENCODER_ERROR or not math.isfinite(y):
                found["encoder_error"] = f"encoder reports an error (angle {y!r})"
            else:
                if self._last_seq is not None and reading.encoder_seq == self._last_seq:
                    self._same_seq += 1
                    if self._same_seq >= lim.frozen_ticks:
                        found["encoder_frozen"] = (
                            f"encoder sample counter stuck at {reading.encoder_seq} "
                            f"for {self._same_seq} readings"
                        )
                else:
                    self._same_seq = 0
                if self._last_reading_k is not None and math.isfinite(self._last_angle):
                    dt = (k - self._last_reading_k) * self.ts
                    step = abs(y - self._last_angle)
                    # either reading may be up to 2 samples old (the staleness bound)
                    bound = lim.max_rate * (dt + 2 * self.ts) + lim.jump_slack
                    if step > bound:
                        found["encoder_jump"] = (
                            f"angle jumped {math.degrees(step):.3f} deg in {dt * 1e3:.1f} ms "
                            f"(plausible at most {math.degrees(bound):.3f} deg)"
                        )
                if not lim.angle_lo <= y <= lim.angle_hi:
                    found["angle_limit"] = (
                        f"angle {math.degrees(y):.2f} deg outside the soft limits "
                        f"[{math.degrees(lim.angle_lo):.2f}, {math.degrees(lim.angle_hi):.2f}] deg"
                    )
                self._last_angle = y
            if math.isfinite(reading.p1) or math.isfinite(reading.p2):
                top = max(reading.p1, reading.p2)
                if top > lim.pressure_max:
                    found["pressure_limit"] = (
                        f"chamber pressure {top / 1e6:.2f} MPa above the limit "
                        f"{lim.pressure_max / 1e6:.2f} MPa"
                    )
            self._last_seq = reading.encoder_seq
            self._last_reading_k = k
        for kind, detail in found.items():
            if kind not in self.active:
                self._latch(kind, detail)
        self.active = found

    def _latch(self, kind: str, detail: str) -> None:
        self.faults.append(Fault(self._k * self.ts, kind, detail))
        self.state = FAULTED
        self.u_last = NEUTRAL

    def fault(self, kind: str, detail: str) -> None:
        """Latch a fault found outside :meth:`observe` (e.g. by the caller)."""
        self._latch(kind, detail)

    def arm(self) -> bool:
        """DISARMED -> ARMED if no fault is active and the link has delivered a reading.

        Returns True if armed: the caller must then re-initialise the controller from the
        current measurement. The slew limit restarts from the neutral.
        """
        if self.state != DISARMED or self.active or self._last_reading_k is None:
            return False
        self.state = ARMED
        self.u_last = NEUTRAL
        return True

    def stop(self) -> None:
        """ARMED -> DISARMED (neutral at once); no effect otherwise."""
        if self.state == ARMED:
            self.state = DISARMED
            self.u_last = NEUTRAL

    def reset(self) -> bool:
        """FAULTED -> DISARMED if no fault is active now; returns whether it reset."""
        if self.state != FAULTED or self.active:
            return False
        self.state = DISARMED
        self._overruns = self._late_io = 0
        self._same_seq = 0
        return True

    # -- the command --------------------------------------------------------------------

    def command(self, u_raw: float, y: float) -> float:
        """The command to write this tick [rad/s] for the controller's ``u_raw`` at angle ``y``.

        Neutral unless ARMED. Armed: a non-finite ``u_raw`` faults (neutral); otherwise it is
        clamped to ±u_max, then to u_last ± slew·Ts, then zeroed if it points outward
        inside the soft-limit margin.
        """
        if self.state != ARMED:
            self.u_last = NEUTRAL
            return NEUTRAL
        lim = self.limits
        if not math.isfinite(u_raw):
            self._latch("command_invalid", f"controller output is {u_raw!r}")
            return NEUTRAL
        u = min(max(u_raw, -lim.u_max), lim.u_max)
        du = lim.slew * self.ts
        u = min(max(u, self.u_last - du), self.u_last + du)
        if (y > lim.angle_hi - lim.margin and u > 0.0) or (
            y < lim.angle_lo + lim.margin and u < 0.0
        ):
            u = NEUTRAL
        self.u_last = u
        return u

    @property
    def state_name(self) -> str:
        """The current state as text."""
        return STATE_NAMES[self.state]
