"""Runtime parts without a rig: fake-clock pacing, the frame decoder, the supervisor."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehakit.runtime import protocol as pr
from ehakit.runtime.hardware import DaqRig
from ehakit.runtime.pacing import Pacer
from ehakit.runtime.supervisor import (
    ARMED,
    DISARMED,
    FAULTED,
    NEUTRAL,
    Limits,
    Reading,
    Supervisor,
)

TS = 1e-3


class FakeClock:
    """Time advances only when the code under test sleeps, plus 1 µs per clock read."""

    def __init__(self):
        self.t = 100.0

    def clock(self):
        self.t += 1e-6
        return self.t

    def sleep(self, s):
        self.t += s


# -- pacing -------------------------------------------------------------------------------


def test_a_3_1_ms_stall_at_1_khz_skips_3_ticks_and_keeps_the_deadline_grid():
    fc = FakeClock()
    pacer = Pacer(TS, clock=fc.clock, sleep=fc.sleep)
    t0 = pacer.start()
    for _ in range(5):
        assert pacer.wait() == 0
    assert pacer.tick == 5
    fc.t += 3.1e-3  # the work of tick 5 stalls for 3.1 ms
    assert pacer.wait() == 3
    assert pacer.missed == 3
    assert pacer.tick == 9  # ticks 6, 7, 8 skipped, never replayed
    assert fc.t >= t0 + 9 * TS  # woke at the grid point ...
    assert fc.t - (t0 + 9 * TS) < 1e-5  # ... and not later than the spin's resolution
    assert pacer.wait() == 0 and pacer.tick == 10
    assert abs(fc.t - (t0 + 10 * TS)) < 1e-5
    late = pacer.lateness_ms()
    assert late["max"] < 0.01 and late["p50"] >= 0.0


def test_overrun_fault_counts_consecutive_late_ticks_not_skipped_deadlines():
    lim = Limits(u_max=100.0, slew=1e6, max_overruns=5)
    ok = Reading(0.0, math.nan, math.nan, 0, 0, False)

    def run(pattern):
        sup = Supervisor(lim, TS)
        k = 0
        for seq, skipped in enumerate(pattern, start=1):
            k += 1 + skipped
            sup.observe(k, ok._replace(encoder_seq=seq), skipped)
        return sup

    assert run([0, 1, 1, 1, 1, 0, 1, 1, 1, 1]).state == DISARMED  # 4 in a row, twice
    sup = run([0, 1, 1, 1, 1, 1])
    assert sup.state == FAULTED and sup.faults[0].kind == "overrun"
    assert run([0, 7, 0, 0]).state == DISARMED  # one long stall is one overrun


# -- frame decoder --------------------------------------------------------------------------


def _measurement(seq, t_us=0, echo=0):
    return pr.encode_measurement(seq, t_us, echo, seq, 0.1, 3e5, 4e5, 1.0, pr.PRESSURE_VALID)


def test_frames_round_trip_and_stream_rules():
    rx = pr.Receiver(pr.COMMAND, max_age=2 * TS)
    f = rx.accept(pr.encode_command(7, 1_000, 12.5, pr.REPLY), now=1.0)
    assert f is not None and f.seq == 7 and f.payload == (12.5, pr.REPLY)
    assert rx.accept(pr.encode_command(7, 1_000, 1.0), now=1.0) is None  # duplicate
    assert rx.accept(pr.encode_command(6, 900, 1.0), now=1.0) is None  # reordered
    # sent 1 ms after frame 7 but arriving 3.5 ms after: 2.5 ms of extra transit, stale
    assert rx.accept(pr.encode_command(8, 2_000, 1.0), now=1.0035) is None
    assert rx.accept(pr.encode_command(9, 3_000, 1.0), now=1.0025) is not None  # 0.5 ms: ok
    assert rx.rejected["duplicate"] == rx.rejected["reordered"] == rx.rejected["stale"] == 1
    assert pr.seq_newer(0, pr.SEQ_MOD - 1)  # the u32 sequence number wraps
    assert len(pr.encode_command(0, 0, 0.0)) == pr.FRAME_SIZE[pr.COMMAND] == 36
    assert len(_measurement(0)) == pr.FRAME_SIZE[pr.MEASUREMENT] == 68


def _check_none_accepted(frames):
    rx = pr.Receiver(pr.MEASUREMENT, max_age=2 * TS)
    assert rx.accept(_measurement(1000), 0.0, age=0.0) is not None
    for data in frames:
        assert rx.accept(data, 0.0, age=0.0) is None
    assert rx.accepted == 1
    return rx


def test_1e5_random_and_mutated_frames_raise_nothing_and_none_is_accepted():
    rng = np.random.default_rng(1)
    n = 100_000
    good = [_measurement(s) for s in range(1000)]  # all older than the accepted 1000
    frames = []
    # random bytes of random length, some with the right magic and version
    lengths = rng.integers(0, 120, n // 4)
    blob = rng.integers(0, 256, int(lengths.sum()), dtype=np.uint8).tobytes()
    at = 0
    for i, m in enumerate(lengths):
        data = blob[at : at + m]
        at += m
        if i % 2 and m >= 6:
            data = pr.MAGIC + bytes([pr.VERSION]) + data[5:]
        frames.append(data)
    # mutations of valid frames: flipped bits, overwritten bytes, truncation, extension
    base = [_measurement(2000 + i) for i in range(n - len(frames))]
    pos = rng.integers(0, pr.FRAME_SIZE[pr.MEASUREMENT], len(base))
    bit = rng.integers(0, 8, len(base))
    kind = rng.integers(0, 5, len(base))
    for data, p, b, k in zip(base, pos, bit, kind, strict=True):
        buf = bytearray(data)
        if k == 0:
            buf[p] ^= 1 << b
        elif k == 1:
            buf[p] = (buf[p] + 1 + b) % 256
            buf[(p + 7) % len(buf)] ^= 0xFF
        elif k == 2:
            buf = buf[:p]
        elif k == 3:
            buf += bytes([b]) * (1 + p % 9)
        else:  # a replayed old frame, valid in itself: duplicate or reordered
            buf = bytearray(good[p % len(good)])
        frames.append(bytes(buf))
    assert len(frames) == n
    rx = _check_none_accepted(frames)
    assert rx.rejected_total == n
    assert rx.rejected["crc"] > 0 and rx.rejected["reordered"] > 0 and rx.rejected["length"] > 0


@settings(max_examples=2000, deadline=None)
@given(
    seq=st.integers(0, 2**32 - 1),
    cut=st.integers(0, 80),
    flips=st.lists(
        st.tuples(st.integers(0, 67), st.integers(1, 255)),
        min_size=1,
        max_size=4,
        unique_by=lambda f: f[0],
    ),
)
def test_hypothesis_mutated_frames_are_rejected(seq, cut, flips):
    data = bytearray(_measurement(seq))
    for p, x in flips:
        data[p] ^= x
    frames = [bytes(data), bytes(data[:cut])]
    rx = pr.Receiver(pr.MEASUREMENT, max_age=1.0)
    for f in frames:
        assert rx.accept(f, 0.0, age=0.0) is None


def test_a_frame_with_a_recomputed_crc_but_a_wrong_length_field_is_rejected():
    data = bytearray(_measurement(1))
    struct.pack_into("<H", data, 6, 40)
    body = bytes(data[:-4])
    data[-4:] = struct.pack("<I", zlib.crc32(body))
    assert pr.parse(bytes(data)) == "length"


# -- supervisor ------------------------------------------------------------------------------

LIM = Limits(
    u_max=500.0, slew=1e5, angle_lo=-1.0, angle_hi=1.0, margin=0.1, pressure_max=5e6,
    link_timeout=0.02, max_overruns=5, max_rate=10.0, jump_slack=1e-3,
)  # fmt: skip

event = st.sampled_from(["none", "none", "none", "arm", "stop", "reset"])
reading = st.one_of(
    st.just("ok"), st.just("ok"), st.just("ok"), st.just("none"), st.just("nan"),
    st.just("jump"), st.just("frozen"), st.just("pressure"), st.just("outside"),
    st.just("error"),
)  # fmt: skip
command = st.one_of(
    st.floats(-5e3, 5e3), st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e308])
)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(event, reading, command, st.integers(0, 3), st.floats(-0.05, 0.05)),
        min_size=1,
        max_size=120,
    )
)
def test_supervisor_commands_only_neutral_unless_armed_and_always_within_limits(steps):
    sup = Supervisor(LIM, TS)
    k, seq, angle, u_prev = 0, 0, 0.0, 0.0
    for ev, kind, u_raw, skipped, move in steps:
        k += 1 + skipped
        angle = min(max(angle + move, -0.95), 0.95)
        r = None
        if kind != "none":
            seq += kind != "frozen"
            y = {"nan": math.nan, "jump": angle + 0.5, "outside": 1.5}.get(kind, angle)
            p = 9e6 if kind == "pressure" else 1e6
            flags = 4 if kind == "error" else 0
            r = Reading(y, p, p, seq, flags, False)
        was = sup.state
        sup.observe(k, r, skipped)
        if was == FAULTED:
            assert sup.state == FAULTED or ev == "reset"  # the latch holds until a reset
        if ev == "arm":
            sup.arm()
        elif ev == "stop":
            sup.stop()
        elif ev == "reset":
            sup.reset()
        state = sup.state
        y_now = r.angle if r is not None and math.isfinite(r.angle) else angle
        u = sup.command(u_raw, y_now)
        if state != ARMED:
            assert u == NEUTRAL
        assert abs(u) <= LIM.u_max
        assert u == NEUTRAL or abs(u - u_prev) <= LIM.slew * TS * (1 + 1e-12)
        if u != NEUTRAL:
            assert math.isfinite(u_raw) and sup.state == ARMED
            assert not (y_now > LIM.angle_hi - LIM.margin and u > 0)
            assert not (y_now < LIM.angle_lo + LIM.margin and u < 0)
        u_prev = u
        if sup.faults:
            assert sup.faults[-1].kind in {
                "link_silent", "overrun", "encoder_error", "encoder_frozen", "encoder_jump",
                "command_invalid", "angle_limit", "pressure_limit",
            }  # fmt: skip


def test_rearm_needs_reset_and_starts_bumpless_from_neutral():
    sup = Supervisor(LIM, TS)
    sup.observe(1, Reading(0.0, math.nan, math.nan, 1, 0, False))
    assert sup.arm() and sup.state == ARMED
    assert sup.command(400.0, 0.0) == pytest.approx(LIM.slew * TS)  # slew from neutral
    assert sup.command(math.nan, 0.0) == NEUTRAL and sup.state == FAULTED
    assert not sup.arm()  # arming a latched fault needs a reset first
    sup.observe(2, Reading(0.0, math.nan, math.nan, 2, 0, False))
    assert sup.reset() and sup.state == DISARMED
    assert sup.arm()
    assert sup.command(-400.0, 0.0) == pytest.approx(-LIM.slew * TS)
    # an active fault blocks the reset
    sup.observe(3, Reading(2.0, math.nan, math.nan, 3, 0, False))
    assert sup.state == FAULTED and not sup.reset()


def test_soft_limit_margin_passes_only_inward_commands():
    sup = Supervisor(LIM, TS)
    sup.observe(1, Reading(0.95, math.nan, math.nan, 1, 0, False))
    assert sup.arm()
    assert sup.command(50.0, 0.95) == NEUTRAL  # outward at the upper margin
    assert sup.command(-50.0, 0.95) == -50.0  # inward passes


def test_daq_template_maps_counts_and_volts():
    written = []
    counts = iter([1000, None])
    rig = DaqRig(lambda: next(counts), written.append, counts_per_rev=4000, u_max=100.0)
    r = rig.read(0.0)
    assert r.angle == pytest.approx(2 * math.pi / 4)
    assert rig.read(0.0) is None and rig.health()["failed_reads"] == 1
    rig.write(0.0)
    rig.write(200.0)
    rig.write(-50.0)
    assert written == [2.5, 5.0, 1.25]  # stop at mid-scale, clamped at full scale


# -- rig serve input ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--start-angle", "1000"], ["--start-angle 1000", "stroke", "-", "deg"]),
        (["--start-angle", "nan"], ["--start-angle nan", "stroke"]),
        (["--start-angle", "-inf"], ["--start-angle -inf", "stroke"]),
        (["--stall-ms", "-5"], ["--stall-ms -5", "(0, 10000] ms"]),
        (["--hold-ms", "nan"], ["--hold-ms nan", "(0, 10000] ms"]),
        (["--rt-priority", "100"], ["--rt-priority 100", "1..99"]),
    ],
)
def test_rig_serve_refuses_bad_input_naming_the_option_and_its_range(args, words):
    from typer.testing import CliRunner

    from ehakit.cli import app

    result = CliRunner().invoke(app, ["rig", "serve", "--port", "0", *args])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "Traceback" not in result.output


# -- the dashboard's shared-memory channel --------------------------------------------------


def test_live_channel_rows_status_and_commands_cross_between_two_handles():
    from ehakit.runtime.dashboard.channel import FIELDS, LiveChannel

    loop = LiveChannel.create(capacity=64)
    page = LiveChannel.attach(loop.name, capacity=64, other_process=False)
    try:
        assert page.rows_since(0)[1].shape == (0, len(FIELDS)) and page.status() is None
        for k in range(10):
            loop.push(*([float(k)] * len(FIELDS)))
        total, rows = page.rows_since(0)
        assert total == 10 and rows[:, 0].tolist() == list(range(10))
        total, rows = page.rows_since(7)
        assert rows[:, 0].tolist() == [7, 8, 9]
        for k in range(10, 200):  # the ring wraps: only rows the writer left intact
            loop.push(*([float(k)] * len(FIELDS)))
        total, rows = page.rows_since(10)
        assert total == 200 and rows[:, 0].tolist() == list(range(137, 200))
        loop.set_status({"state": "ARMED", "faults": [], "t": 1.5})
        assert page.status() == {"state": "ARMED", "faults": [], "t": 1.5}
        assert loop.poll() == []
        for cmd in ("arm", "bogus", "stop", "reset"):
            page.send(cmd)  # unknown commands never reach the loop
        assert loop.poll() == ["arm", "stop", "reset"] and loop.poll() == []
        assert not page.ended
        loop.end()
        assert page.ended
    finally:
        page.close()
        loop.close()
