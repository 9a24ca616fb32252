"""The runtime on a deterministic clock: ``ehakit run``'s loop against the virtual rig in
simulated time (:class:`ehakit.runtime.clock.VirtualClock`, an in-process virtual rig).

Everything here is exact whatever the machine's load: the pacer, the link, the rig and
the OS's interference (scripted stalls) all run on one virtual clock. The wall-clock
tests against ``ehakit rig serve`` (tests/test_runtime_rig.py) keep only what holds on a
loaded machine.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

import ehakit as ek
from ehakit.reference import reference_at
from ehakit.runtime.clock import VirtualClock
from ehakit.runtime.log import ChunkLog, MemoryChunks
from ehakit.runtime.pacing import Pacer
from ehakit.runtime.protocol import HOLD_EXPIRED
from ehakit.runtime.runner import RunSettings, run
from ehakit.runtime.supervisor import (
    default_pressure_limit,
    relief_pressure,
    rig_limits,
)
from ehakit.runtime.virtual_rig import FaultPlan, in_process
from ehakit.sim.run import resolve

TS = 1e-3
READ_COST = 1e-6  # [s] per clock read: a tick's own work takes a few µs of virtual time


class ScriptedPacer(Pacer):
    """A pacer on a virtual clock that schedules OS stalls relative to its grid:
    ``stalls`` = [(tick k, offset from its deadline [s], length [s]), ...]."""

    def __init__(self, clock: VirtualClock, stalls=(), **kw):
        super().__init__(TS, clock=clock.now, sleep=clock.sleep, **kw)
        self.vclock = clock
        self.stalls = stalls

    def start(self) -> float:
        t0 = super().start()
        for k, offset, length in self.stalls:
            self.vclock.stall(t0 + k * TS + offset, length)
        return t0


def virtual_run(
    controller="pid",
    *,
    rig: str = "default-rig",
    scenario: str = "fast-light",
    duration: float | None = None,
    eval_window: float | None = None,
    faults: FaultPlan | None = None,
    pressure: bool = False,
    stalls=(),
    limits_rig: str | None = None,
    limits: dict | None = None,
    settings: dict | None = None,
    served_rig: ek.Rig | None = None,
):
    """One run of the real loop against an in-process virtual rig in simulated time.
    ``controller``: a name, or a function of the clock that returns a controller object.
    Returns (outcome, the log as a DataFrame, the virtual rig, the limits)."""
    the_rig = ek.load_rig(rig)
    scen = ek.load_scenario(scenario)
    over = {}
    if duration is not None:
        over["duration"] = duration
        over["eval_window"] = min(scen.eval_window, duration)
    if eval_window is not None:
        over["eval_window"] = eval_window
    scen = scen.with_overrides(over) if over else scen
    clock = VirtualClock(start=1000.0, read_cost=READ_COST)
    hw, vrig = in_process(
        served_rig or the_rig, clock, start_angle=scen.start_angle, load_mass=scen.load_mass,
        faults=faults, pressure=pressure,
    )  # fmt: skip
    if isinstance(controller, str):
        ctrl = resolve(ek.make_controller(controller), the_rig)
    else:
        ctrl = controller(clock)
    lim = rig_limits(ek.load_rig(limits_rig) if limits_rig else the_rig, ctrl.u_limit,
                     **(limits or {}))  # fmt: skip
    sink = MemoryChunks()
    log = ChunkLog(sink, 1000, pressure=pressure)
    run_settings = RunSettings(TS, scen.duration, scen.eval_window, lim, **(settings or {}))
    pacer = ScriptedPacer(clock, stalls)
    outcome = run(ctrl, hw, scen.reference, run_settings, log, pacer=pacer)
    log.flush()
    frame = pd.DataFrame({c: sink.column(c) for c in log.columns})
    return outcome, frame, vrig, lim


@pytest.fixture(scope="module")
def pid_run():
    return virtual_run("pid")


# -- tracking -----------------------------------------------------------------------------


def test_a_10_s_run_in_virtual_time_tracks_as_simulate_does(pid_run):
    out, log, _, _ = pid_run
    assert out.state == "completed" and out.faults == [] and out.missed_deadlines == 0
    sim = ek.simulate(ek.make_controller("pid"), "fast-light", "default-rig").metrics()
    # The same plant and controller step; the rig samples and applies commands a few µs
    # into each tick instead of at its boundary, and arms after 20 healthy ticks.
    for key in ("Me_deg", "mu_deg", "sigma_deg"):
        assert out.metrics[key] == pytest.approx(sim[key], rel=0.01), key
    assert out.window == {
        "grid_ticks": 2000, "skipped": 0, "not_armed": 0, "no_reading": 0, "used": 2000,
    }  # fmt: skip
    assert out.armed_ticks == 10_000 and len(log) == out.ticks
    assert np.array_equal(log["k"], np.arange(len(log)))  # nothing lost, nothing repeated


@pytest.mark.parametrize("rig", ["table1-low-leak", "air-friction-rig"])
def test_a_10_s_esmobc_run_in_virtual_time_tracks_within_1_5x_of_simulate(rig):
    # ESMOBC's sliding-mode command is chaotic: µs of difference in when the rig samples
    # and applies it change its trajectory after ~60 ms (measured: Me 0.920 against
    # 0.924 deg on table1-low-leak, 0.118 against 0.108 on air-friction-rig).
    out, _, _, _ = virtual_run("esmobc", rig=rig)
    assert out.state == "completed" and out.faults == [] and out.missed_deadlines == 0
    sim = ek.simulate(ek.make_controller("esmobc"), "fast-light", rig).metrics()
    for key in ("Me_deg", "mu_deg"):
        assert sim[key] / 1.5 <= out.metrics[key] <= 1.5 * sim[key], key


def test_every_tick_logs_its_timing_and_the_send_time_is_the_read_plus_the_work(pid_run):
    out, log, _, _ = pid_run
    # On time: every tick starts within the spin's resolution of its deadline ...
    assert (log["lateness_ms"] >= 0).all() and (log["lateness_ms"] < 0.01).all()
    # ... the OS woke every sleep on time (the clock reads of the spin are its only cost) ...
    assert log["wake_ms"].max() < 0.01
    # ... and the command leaves a few clock reads after the deadline (no reply delay).
    assert (log["send_ms"] > 0).all() and (log["send_ms"] < 0.02).all()
    assert out.timing["late_wakes"] == 0 and out.timing["late_replies"] == 0
    assert out.timing["send_ms"]["max"] == pytest.approx(log["send_ms"].max())


def test_a_reply_delay_shows_in_send_ms():
    out, log, _, _ = virtual_run(duration=0.5, faults=FaultPlan(delay=3e-4))
    assert out.state == "completed"
    armed = log[log["state"] == 1]
    # deadline -> request -> reply 0.3 ms later -> controller -> command handed over
    assert (armed["send_ms"] >= 0.3).all() and (armed["send_ms"] < 0.32).all()


# -- lateness and skipped deadlines ---------------------------------------------------------


def test_a_wake_up_3_5_ms_late_skips_the_deadlines_it_missed_and_keeps_the_reference_fresh():
    # The OS deschedules the loop 0.5 ms before the deadline of tick 300 (while it sleeps)
    # for 3.5 ms: it wakes 3.0 ms after that deadline.
    out, log, _, _ = virtual_run(duration=1.0, stalls=[(300, -0.5e-3, 3.5e-3)])
    assert out.state == "completed" and out.faults == []
    assert out.missed_deadlines == 4 and out.timing["late_wakes"] == 1
    row = log[log["skipped"] > 0]
    assert len(row) == 1 and int(row["k"].iloc[0]) == 304 and int(row["skipped"].iloc[0]) == 4
    # it waited for the next grid point ahead of the wake-up (tick 304, 1 ms later) ...
    assert row["lateness_ms"].iloc[0] < 0.01
    # ... and logs how late the OS woke it: 3.5 ms stall - 0.3 ms left of the sleep
    assert row["wake_ms"].iloc[0] == pytest.approx(3.2, abs=0.01)
    assert not log["k"].isin([300, 301, 302, 303]).any()  # never an executed stale tick
    assert (log["lateness_ms"] < 1.0).all()  # no executed tick starts a period late
    # every armed tick's reference is the one of its own grid time
    ref = ek.load_scenario("fast-light").reference.pack()
    armed = log[log["state"] == 1]
    k_arm = int(armed["k"].iloc[0])
    expect = [reference_at(ref, (k - k_arm) * TS)[0] for k in armed["k"]]
    np.testing.assert_array_equal(armed["ref"].to_numpy(), expect)


class SlowUpdate:
    """A controller whose ``n``-th update (after the loop's warm-up call) computes for
    ``seconds`` of virtual time: a tick whose own work overruns."""

    u_limit = 2000.0

    def __init__(self, clock: VirtualClock, n: int, seconds: float):
        self.inner = ek.make_controller("pid", u_limit=self.u_limit)
        self.clock, self.n, self.seconds, self.calls = clock, n, seconds, -1

    def init(self, y):
        return self.inner.init(y)

    def update(self, state, y, ref, ts):
        self.calls += 1
        if self.calls == self.n:
            self.clock.sleep(self.seconds)
        return self.inner.update(state, y, ref, ts)


def test_an_overrunning_tick_skips_to_the_next_grid_point_and_counts_once():
    # the 300th update computes for 2.3 ms: the next 2 deadlines pass
    out, log, _, _ = virtual_run(lambda clock: SlowUpdate(clock, n=300, seconds=2.3e-3),
                                 duration=1.0)  # fmt: skip
    k, skipped = log["k"].to_numpy(), log["skipped"].to_numpy()
    assert out.state == "completed" and out.missed_deadlines == 2
    i = int(np.flatnonzero(skipped)[0])
    assert k[i] == k[i - 1] + 3 and skipped[i] == 2  # no tick replayed
    assert log["lateness_ms"].iloc[i] < 0.01  # waited for the grid point ahead
    assert out.timing["late_wakes"] == 0  # the work overran; the OS did not wake it late


def test_metrics_cover_the_ticks_that_ran_when_the_window_is_the_whole_run():
    # An identification-style scenario: the index window equals the run (2 s); three
    # 2.5 ms stalls while sleeping, each costing 3 deadlines (no fault: 1 overrun each).
    stalls = [(k, -0.5e-3, 2.5e-3) for k in (500, 1200, 1800)]
    out, log, _, _ = virtual_run(duration=2.0, eval_window=2.0, stalls=stalls)
    assert out.state == "completed" and out.missed_deadlines == 9
    assert out.window == {
        "grid_ticks": 2000, "skipped": 9, "not_armed": 0, "no_reading": 0, "used": 1991,
    }  # fmt: skip
    armed = log[log["state"] == 1]
    e = np.degrees(np.abs(armed["y"] - armed["ref"]))
    assert out.metrics["Me_deg"] == pytest.approx(e.max())
    assert out.metrics["mu_deg"] == pytest.approx(e.mean())


def test_metrics_are_withheld_when_fewer_than_half_the_window_ran():
    # The loop stalls for 0.6 s of a 1 s window: 600 deadlines missed (one overrun).
    out, _, _, _ = virtual_run(duration=1.0, eval_window=1.0, stalls=[(300, -0.5e-3, 0.6)])
    assert out.state == "completed"
    assert out.window["skipped"] >= 600 and out.window["used"] < 500
    assert out.metrics["Me_deg"] is None


def test_five_consecutive_late_wake_ups_fault_and_four_do_not():
    def stalls(n):  # each executed tick after a wake-up 1.1 ms late (2 deadlines missed)
        return [(300 + 3 * i, -0.5e-3, 1.6e-3) for i in range(n)]

    out, log, _, _ = virtual_run(duration=1.0, stalls=stalls(4))
    assert out.state == "completed" and out.missed_deadlines == 8
    out, log, _, _ = virtual_run(duration=1.0, stalls=stalls(5))
    assert out.state == "faulted" and [f.kind for f in out.faults] == ["overrun"]
    assert int(log["k"].iloc[-1]) == 314 and out.missed_deadlines == 10
    assert log["u"].iloc[-1] == 0.0 and log["state"].iloc[-1] == 2


# -- the link and the rig's faults -----------------------------------------------------------


def test_dropping_19_replies_keeps_running_and_20_faults_in_the_20th_tick():
    out, log, _, _ = virtual_run(duration=0.8, faults=FaultPlan(drop_burst=(0.4, 19)))
    assert out.state == "completed"
    assert log["y"].isna().sum() == 19
    out, log, _, _ = virtual_run(duration=0.8, faults=FaultPlan(drop_burst=(0.4, 20)))
    assert out.state == "faulted" and [f.kind for f in out.faults] == ["link_silent"]
    missing = np.flatnonzero(log["y"].isna().to_numpy())
    assert len(missing) == 20 and np.all(np.diff(missing) == 1)
    fault = log.iloc[-1]
    assert fault.name == missing[-1] and fault["state"] == 2 and fault["u"] == 0.0
    assert out.faults[0].t == pytest.approx(fault["t"])


def test_a_stalled_rig_trips_the_overrun_fault_on_its_late_replies():
    # From 0.3 s the rig answers each read 1.5 ms late: each reply answers the previous
    # tick's read (late), so 5 ticks in a row overrun.
    out, log, _, _ = virtual_run(duration=3.0, faults=FaultPlan(stall_at=0.3))
    assert out.state == "faulted" and [f.kind for f in out.faults] == ["overrun"]
    assert "in 5 of them the rig's reply came after" in out.faults[0].detail
    assert 0.3 < out.faults[0].t < 0.32
    assert (log["state"] == 1).sum() > 250  # armed and running before the stall


@pytest.mark.parametrize(
    ("faults", "kind"),
    [(FaultPlan(freeze_encoder_at=0.3), "encoder_frozen"),
     (FaultPlan(encoder_jump_at=0.3), "encoder_jump")],
)  # fmt: skip
def test_encoder_faults_latch_to_neutral(faults, kind):
    out, log, _, _ = virtual_run(duration=3.0, faults=faults)
    assert out.state == "faulted" and [f.kind for f in out.faults] == [kind]
    assert 0.2999 < out.faults[0].t < 0.31
    assert log["u"].iloc[-1] == 0.0


# -- pressure ---------------------------------------------------------------------------------


def test_the_default_pressure_limit_sits_above_what_the_relief_valves_allow():
    for name in ("table1-low-leak", "air-friction-rig", "paper-rig"):
        plant = ek.load_rig(name).plant
        full_open = plant.p_tank + plant.relief_setting + plant.relief_override
        assert relief_pressure(plant) >= full_open
        assert default_pressure_limit(plant) == pytest.approx(
            relief_pressure(plant) + 0.1 * (relief_pressure(plant) - plant.p_tank)
        )
    # a relief valve too small for the pump's flow lets the pressure rise above full open
    small = ek.load_rig("table1-low-leak").with_overrides({"plant.relief_area": 5e-8}).plant
    assert relief_pressure(small) > small.p_tank + small.relief_setting + small.relief_override


@pytest.mark.parametrize(("rig", "at_relief"), [("table1-low-leak", True),
                                                ("air-friction-rig", False)])  # fmt: skip
def test_esmobc_on_a_rig_reporting_pressure_runs_its_first_seconds_without_a_trip(rig, at_relief):
    # On table1-low-leak ESMOBC's command is a relay that drives the pump against the
    # relief valves from 35 ms on (in simulation too); on air-friction-rig it tracks
    # smoothly, far below them. Neither is a reason to stop a rig whose relief valves work.
    out, log, _, lim = virtual_run("esmobc", rig=rig, duration=1.5, pressure=True)
    assert out.state == "completed" and out.faults == [], out.faults
    plant = ek.load_rig(rig).plant
    p = np.maximum(log["p1"], log["p2"])
    assert p.max() < lim.pressure_max
    assert (p.max() > plant.p_tank + plant.relief_setting) == at_relief
    # the start transient is the simulation's: the first 20 armed commands bit for bit
    sim = ek.simulate(ek.make_controller("esmobc"), "fast-light", rig)
    armed = log[log["state"] == 1]
    np.testing.assert_array_equal(armed["u"].to_numpy()[:20], sim["u"][:20])


def test_a_relief_set_higher_than_the_rig_file_says_trips_the_pressure_limit():
    # The served rig's relief valves open at 20 MPa, the supervisor's rig file says 10:
    # ESMOBC's relay on table1-low-leak builds more than the limit and trips it.
    served = ek.load_rig("table1-low-leak").with_overrides({"plant.relief_setting": 2e7})
    out, log, _, lim = virtual_run(
        "esmobc", rig="table1-low-leak", duration=1.0, pressure=True, served_rig=served
    )
    assert out.state == "faulted" and [f.kind for f in out.faults] == ["pressure_limit"]
    p = np.maximum(log["p1"], log["p2"])
    assert p.iloc[-1] > lim.pressure_max and (p.iloc[:-1] <= lim.pressure_max).all()
    assert log["u"].iloc[-1] == 0.0


def test_an_explicit_pressure_limit_trips_at_once():
    # The load holds ~3.3 bar in the lower chamber at rest: a 0.2 MPa limit trips before
    # arming.
    out, log, _, _ = virtual_run(duration=0.5, pressure=True, limits={"pressure_limit": 2e5})
    assert [f.kind for f in out.faults] == ["pressure_limit"] and out.faults[0].t == 0.0
    assert (log["u"] == 0.0).all()


def test_no_pressure_columns_without_pressure(pid_run):
    assert "p1" not in pid_run[1].columns


# -- limits, commands and the rig's hold --------------------------------------------------------


def test_soft_angle_limits_pass_only_inward_commands_inside_the_margin():
    # fast-light goes to 45 deg: with limits -20..15 deg and the 5 deg margin, above 10 deg
    # only inward (negative) commands pass
    limits = {"angle_limits": (math.radians(-20.0), math.radians(15.0))}
    out, log, _, _ = virtual_run(duration=2.0, limits=limits)
    inside = log["y"] > math.radians(10.0)
    assert inside.any() and (log.loc[inside, "u"] <= 0.0).all()
    assert (log.loc[inside, "u_ctrl"] > 0).any()  # the controller wanted out; held back
    assert out.state == "completed"
    # starting outside the limits (the rig rests at 5 deg) faults before arming
    out, log, _, _ = virtual_run(duration=1.0, limits={"angle_limits": (0.5, 1.0)})
    assert out.state == "faulted" and [f.kind for f in out.faults] == ["angle_limit"]
    assert (log["u"] == 0.0).all() and out.armed_ticks == 0


class NanAfter:
    """PID whose output turns NaN after ``n`` updates."""

    u_limit = 2000.0

    def __init__(self, n: int):
        self.inner = ek.make_controller("pid", u_limit=self.u_limit)
        self.n, self.calls = n, -1  # -1: the loop's warm-up call is not an update

    def init(self, y):
        return self.inner.init(y)

    def update(self, state, y, ref, ts):
        self.calls += 1
        u, state = self.inner.update(state, y, ref, ts)
        return (math.nan if self.calls > self.n else u), state


def test_a_non_finite_command_faults_to_neutral_in_its_tick():
    out, log, _, _ = virtual_run(lambda clock: NanAfter(100), duration=2.0)
    assert out.state == "faulted" and [f.kind for f in out.faults] == ["command_invalid"]
    u, state, u_ctrl = (log[c].to_numpy() for c in ("u", "state", "u_ctrl"))
    assert u[-1] == 0.0 and state[-1] == 2 and np.isfinite(u).all()
    assert np.isnan(u_ctrl[-1]) and out.armed_ticks == 100  # the 100th update's tick ran


def test_the_rig_holds_a_command_only_for_its_hold_time():
    clock = VirtualClock(start=5.0)
    hw, vrig = in_process(ek.load_rig("default-rig"), clock, start_angle=0.1)  # 50 ms hold
    hw.write(50.0)
    clock.sleep(0.03)
    reading = hw.read(clock.t + 1e-3)  # the read repeats the command: the hold restarts
    assert reading is not None and not reading.flags & HOLD_EXPIRED
    clock.sleep(0.051)
    reading = hw.read(clock.t + 1e-3)
    assert reading.flags & HOLD_EXPIRED  # the rig had stopped the pump by itself
    assert vrig.counters["hold_expired"] == 1
