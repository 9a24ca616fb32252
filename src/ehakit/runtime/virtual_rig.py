"""The virtual rig: the truth plant on a clock behind the frame protocol.

:class:`VirtualRig` integrates the plant (:func:`ehakit.plant.hold`, the simulator's
compiled step, in ``Ts/substeps`` RK4 steps) up to the time of every event, applies each
valid COMMAND the moment it arrives, answers a COMMAND with the REPLY flag by sampling
the encoder, and stops the pump (neutral) if no valid command arrived for
``hold_timeout`` seconds. It is served two ways:

- over UDP on the wall clock by :class:`UdpRigServer` (``ehakit rig serve`` runs it in
  its own process);
- in the host's own process on a :class:`~ehakit.runtime.clock.VirtualClock` by
  :class:`InProcessLink`, a transport for :class:`~ehakit.runtime.hardware.FrameHardware`:
  the runtime then runs in simulated time, deterministically (:func:`in_process`).

Faults it injects, so each of the runtime's fault paths can be tested (times are seconds
after the first valid command of a session, i.e. of one ``ehakit run``):

- ``drop`` P: each reply is lost with probability P; ``drop_burst`` (S, N): N replies
  in a row are lost from time S;
- ``delay``: every reply leaves that many seconds late;
- ``corrupt`` P: one byte of a reply is flipped with probability P;
- ``freeze_encoder_at`` S: from S the encoder returns its last reading and its sample
  counter stops (a hung encoder interface);
- ``encoder_jump_at`` S: from S the encoder reads ``encoder_jump`` rad more (a
  miscount);
- ``stall_at`` S: from S the rig's I/O takes ``stall`` seconds (default 1.5 samples)
  to answer each read: a driver whose transaction outlasts the sample period.
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import math
import random
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ehakit.params.rig import Rig
from ehakit.plant import drive, health, hold, initial_state, pack_plant, stroke
from ehakit.runtime.clock import VirtualClock
from ehakit.runtime.hardware import FrameHardware
from ehakit.runtime.protocol import (
    COMMAND,
    ENCODER_ERROR,
    HOLD_EXPIRED,
    MAX_FRAME,
    PRESSURE_VALID,
    REPLY,
    Receiver,
    encode_measurement,
)
from ehakit.sim.kernel import measure

SESSION_IDLE = 0.1  # [s] of silence after which another sender may take over the rig


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject (see the module notes). Probabilities in [0, 1], times in s."""

    drop: float = 0.0
    drop_burst: tuple[float, int] | None = None
    delay: float = 0.0
    corrupt: float = 0.0
    freeze_encoder_at: float | None = None
    encoder_jump_at: float | None = None
    encoder_jump: float = math.radians(10.0)
    stall_at: float | None = None
    stall: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"--{name} = {value!r}: a probability in [0, 1]")
        if not 0.0 <= self.delay <= 10.0:
            raise ValueError(f"--delay = {self.delay * 1e3:g} ms: allowed 0 .. 10000 ms")
        for name in ("freeze_encoder_at", "encoder_jump_at", "stall_at"):
            value = getattr(self, name)
            if value is not None and not value >= 0.0:
                raise ValueError(f"--{name.replace('_', '-')} = {value!r}: a time >= 0 s")
        if self.stall is not None and not 0.0 < self.stall <= 10.0:
            raise ValueError(f"--stall-ms {self.stall * 1e3:g}: allowed (0, 10000] ms")
        if self.drop_burst is not None and not (
            self.drop_burst[0] >= 0 and self.drop_burst[1] >= 1
        ):
            raise ValueError(f"--drop-burst {self.drop_burst}: need S >= 0 and N >= 1")


class VirtualRig:
    """The truth plant of ``rig`` behind the frame protocol (no transport of its own).

    ``start_angle`` [rad] with the load ``load_mass`` [kg] held; ``pressure`` makes the
    rig report p1/p2 (a rig with pressure sensors); ``hold_timeout`` [s] bounds how long
    the last command is held without a new one; ``clock`` [s] is read once, for the
    plant's start time. Whoever serves the rig sets :attr:`send` (how a reply leaves) and
    calls :meth:`advance` and :meth:`handle` with its clock's time.
    """

    def __init__(
        self,
        rig: Rig,
        *,
        load_mass: float | None = None,
        start_angle: float = 0.0,
        faults: FaultPlan | None = None,
        pressure: bool = False,
        hold_timeout: float = 0.05,
        clock: Callable[[], float] = time.perf_counter,
    ):
        if not 0.0 < hold_timeout <= 10.0:
            raise ValueError(f"--hold-ms {hold_timeout * 1e3:g}: allowed (0, 10000] ms")
        plant = rig.plant if load_mass is None else dataclasses.replace(rig.plant, mass=load_mass)
        lo, hi = stroke(plant)
        if not lo < start_angle < hi:
            raise ValueError(
                f"--start-angle {math.degrees(start_angle):g} deg: allowed inside the "
                f"actuator's stroke ({math.degrees(lo):.1f}, {math.degrees(hi):.1f}) deg "
                f"(set by plant.V01, V02 and Da of rig {rig.name!r})"
            )
        self.rig = rig
        self._p = pack_plant(plant)
        self._counts = float(rig.sensor.counts_per_rev)
        self.ts = rig.timing.sample_time
        self._h = self.ts / int(rig.timing.substeps)
        self.x = initial_state(plant, start_angle)
        self.faults = faults or FaultPlan()
        self.stall = self.faults.stall if self.faults.stall is not None else 1.5 * self.ts
        self.pressure = pressure
        self.hold_timeout = hold_timeout
        self.clock = clock
        self._rng = random.Random(self.faults.seed)
        self.send: Callable[[bytes, object], None] = lambda data, addr: None
        self.receiver = Receiver(COMMAND, max_age=2 * self.ts)
        self._t_plant = clock()
        self._u = 0.0  # held command [rad/s]
        self._t_cmd = -math.inf  # when it arrived
        self._expired = False  # the hold ran out since the last command
        self._host = None
        self._t_host = -math.inf
        self._session_start = 0.0
        self._seq = 0
        self._enc_seq = 0
        self._enc_angle = float(measure(self.x[0], 0.0, self._counts))
        self._burst_left = self.faults.drop_burst[1] if self.faults.drop_burst else 0
        self._outbox: list[tuple[float, int, bytes, tuple]] = []
        self.broken: str | None = None
        self.counters = {
            "commands": 0, "replies": 0, "dropped": 0, "corrupted": 0, "delayed": 0,
            "foreign": 0, "non_finite": 0, "hold_expired": 0,
        }  # fmt: skip

    # -- plant ---------------------------------------------------------------------------

    def _integrate(self, until: float) -> None:
        """Advance the plant to clock time ``until`` with the held command."""
        if self.broken:
            self._t_plant = until
            return
        expiry = self._t_cmd + self.hold_timeout
        if self._u != 0.0 and self._t_plant < expiry <= until:
            self._run(expiry)
            self._u = 0.0
            self._expired = True
            self.counters["hold_expired"] += 1
        self._run(until)

    def _run(self, until: float) -> None:
        n = int((until - self._t_plant) / self._h)
        if n <= 0:
            return
        hold(self.x, drive(self.x, self._u, self._p), self._p, self._h, n)
        self._t_plant += n * self._h
        x = self.x
        code = health(x[0], x[1], x[2], x[3], x[4], self._p)
        if code:
            from ehakit.plant import HEALTH_MESSAGES

            self.broken = HEALTH_MESSAGES[code]

    # -- frames --------------------------------------------------------------------------

    def handle(self, data: bytes, addr, now: float) -> None:
        """One datagram from ``addr`` received at ``now``."""
        if self._host is not None and addr != self._host and now - self._t_host < SESSION_IDLE:
            self.counters["foreign"] += 1
            return
        new_session = addr != self._host
        if new_session:
            self.receiver.reset()
        frame = self.receiver.accept(data, now)
        if frame is None:
            return
        if new_session:
            self._host, self._session_start = addr, now
            self._burst_left = self.faults.drop_burst[1] if self.faults.drop_burst else 0
        self._t_host = now
        self.counters["commands"] += 1
        u, flags = frame.payload
        if not math.isfinite(u):
            self.counters["non_finite"] += 1
            u = 0.0
        self._u, self._t_cmd = u, now
        expired, self._expired = self._expired, False
        if flags & REPLY:
            self._reply(frame.seq, now, expired)

    def _reply(self, echo: int, now: float, expired: bool) -> None:
        plan = self.faults
        s = now - self._session_start
        frozen = plan.freeze_encoder_at is not None and s >= plan.freeze_encoder_at
        if not frozen:
            jump = plan.encoder_jump if (
                plan.encoder_jump_at is not None and s >= plan.encoder_jump_at
            ) else 0.0  # fmt: skip
            self._enc_angle = float(measure(self.x[0] + jump, 0.0, self._counts))
            self._enc_seq += 1
        flags = 0
        p1 = p2 = 0.0
        if self.pressure:
            flags |= PRESSURE_VALID
            p1, p2 = float(self.x[2]), float(self.x[3])
        if expired:  # the previous command timed out before this one came
            flags |= HOLD_EXPIRED
        if self.broken:
            flags |= ENCODER_ERROR
        data = encode_measurement(
            self._seq, int(now * 1e6), echo, self._enc_seq, self._enc_angle, p1, p2,
            self._u, flags,
        )  # fmt: skip
        self._seq += 1
        if plan.drop_burst is not None and s >= plan.drop_burst[0] and self._burst_left > 0:
            self._burst_left -= 1
            self.counters["dropped"] += 1
            return
        if plan.drop and self._rng.random() < plan.drop:
            self.counters["dropped"] += 1
            return
        if plan.corrupt and self._rng.random() < plan.corrupt:
            i = self._rng.randrange(len(data))
            data = data[:i] + bytes([data[i] ^ (1 << self._rng.randrange(8))]) + data[i + 1 :]
            self.counters["corrupted"] += 1
        late = plan.delay + (self.stall if plan.stall_at is not None and s >= plan.stall_at else 0)
        if late > 0:
            self.counters["delayed"] += 1
            heapq.heappush(self._outbox, (now + late, self._seq, data, self._host))
        else:
            self._send(data, self._host)

    def _send(self, data: bytes, addr) -> None:
        try:
            self.send(data, addr)
            self.counters["replies"] += 1
        except OSError:
            pass

    # -- time ----------------------------------------------------------------------------

    def advance(self, now: float) -> None:
        """Integrate the plant to ``now`` [s] and send the delayed replies due by then."""
        self._integrate(now)
        while self._outbox and self._outbox[0][0] <= now:
            _, _, frame, addr = heapq.heappop(self._outbox)
            self._send(frame, addr)

    def next_release(self) -> float | None:
        """When the next delayed reply is due [s], or None."""
        return self._outbox[0][0] if self._outbox else None

    def summary(self) -> dict:
        """Counters, rejected frames by reason and the plant's last state, for the exit line."""
        return {
            **self.counters,
            "accepted": self.receiver.accepted,
            "rejected": {k: v for k, v in self.receiver.rejected.items() if v},
            "angle_deg": float(np.degrees(self.x[0])),
            "broken": self.broken,
        }


class UdpRigServer:
    """Serves ``rig`` on the wall clock over UDP on ``host:port`` (port 0: any free one)."""

    def __init__(self, rig: VirtualRig, host: str = "127.0.0.1", port: int = 0):
        self.rig = rig
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        rig.send = self.sock.sendto

    @property
    def port(self) -> int:
        """The UDP port bound."""
        return self.address[1]

    def serve(self, should_stop: Callable[[], bool], housekeeping: float = 1e-3) -> None:
        """Serve until ``should_stop()``; wakes at least every ``housekeeping`` seconds."""
        sock, rig = self.sock, self.rig
        clock = rig.clock
        while not should_stop():
            now = clock()
            due = rig.next_release()
            wait = housekeeping if due is None else min(housekeeping, due - now)
            data = addr = None
            # select() waits with µs resolution; a socket timeout would round up to 1 ms
            if select.select((sock,), (), (), max(wait, 0.0))[0]:
                try:
                    data, addr = sock.recvfrom(MAX_FRAME + 16)
                except OSError:  # nothing after all, or an ICMP error: no data
                    data = None
            now = clock()
            rig.advance(now)
            if data is not None:
                rig.handle(data, addr, now)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class InProcessLink:
    """The host's end of a link to ``rig`` in the same process, in the simulated time of
    ``clock`` (a :class:`~ehakit.runtime.hardware.Transport`).

    A command reaches the rig the moment it is sent; a reply is received when the rig
    sends it (at once, or after the rig's injected delay or stall). :meth:`recv` moves
    the clock to the reply's arrival, or to ``until`` if none comes by then.
    """

    ADDRESS = ("in-process", 0)

    def __init__(self, rig: VirtualRig, clock: VirtualClock):
        self.rig = rig
        self.clock = clock
        self._inbox: collections.deque[bytes] = collections.deque()
        rig.send = lambda data, addr: self._inbox.append(data)

    def send(self, data: bytes) -> None:
        """Hand a datagram to the rig now."""
        now = self.clock.t
        self.rig.advance(now)
        self.rig.handle(data, self.ADDRESS, now)

    def recv(self, until: float) -> bytes | None:
        """The next reply, advancing the clock to when it arrives (at most ``until``)."""
        while not self._inbox:
            due = self.rig.next_release()
            if due is None or due > until:
                self.clock.advance_to(until)
                return None
            self.clock.advance_to(due)
            self.rig.advance(self.clock.t)
        return self._inbox.popleft()

    def close(self) -> None:
        """Nothing to release."""


def in_process(rig: Rig, clock: VirtualClock, **options) -> tuple[FrameHardware, VirtualRig]:
    """The runtime's hardware for a :class:`VirtualRig` of ``rig`` running in this process
    in the simulated time of ``clock``, and that rig (``options``: :class:`VirtualRig`'s).

    Run :func:`ehakit.runtime.runner.run` with it and a
    ``Pacer(ts, clock=clock.now, sleep=clock.sleep)``: a deterministic run of the whole
    runtime (pacing, protocol, supervisor, log) against the truth plant, whatever the
    machine's load.
    """
    vrig = VirtualRig(rig, clock=lambda: clock.t, **options)
    link = InProcessLink(vrig, clock)
    return FrameHardware(link, rig.timing.sample_time, clock=clock.now, url="in-process"), vrig
