"""Hardware adapters: what the runtime drives, and the adapters that implement it.

The runtime needs three things from a rig (:class:`Hardware`): read the angle once per
tick, write the pump command, report link health. Adapters here:

- :class:`UdpHardware`, the frame protocol of docs/protocol.md over UDP (the virtual rig
  ``ehakit rig serve`` speaks it; so can a microcontroller next to a real rig), and
  :class:`FrameHardware`, the same protocol over any :class:`Transport` (e.g. an
  in-process virtual rig on a virtual clock: :mod:`ehakit.runtime.virtual_rig`);
- :class:`SimulatedHardware`, the truth plant in-process, one sample per write (a dry run
  reproduces :func:`ehakit.simulate` bit for bit);
- :class:`DaqRig`, the template for a real rig: an encoder counter and an analog motor
  driver behind any DAQ or serial link, given as two functions.
"""

from __future__ import annotations

import dataclasses
import math
import select
import socket
import time
from collections.abc import Callable
from typing import Protocol
from urllib.parse import urlparse

from ehakit._jit import njit
from ehakit.params.rig import Rig
from ehakit.plant import drive, hold, initial_state, pack_plant
from ehakit.runtime.protocol import (
    ENCODER_ERROR,
    HEADER,
    MAX_FRAME,
    MEASUREMENT,
    NO_ECHO,
    PRESSURE_VALID,
    REPLY,
    SEQ_MOD,
    Receiver,
    encode_command,
)
from ehakit.runtime.supervisor import Reading
from ehakit.sim.kernel import measure

NAN = math.nan


class Hardware(Protocol):
    """The interface the runtime drives, once per tick: read, (compute), write."""

    def read(self, until: float) -> Reading | None:
        """This tick's measurement, waiting at most until clock time ``until`` [s];
        None if no valid reading arrived. Must not block past ``until``."""
        ...

    def write(self, u: float) -> None:
        """Command the pump speed ``u`` [rad/s] (held by the rig until the next write)."""
        ...

    def health(self) -> dict[str, int]:
        """Link counters (frames accepted, rejected by reason, ...), for logs and display."""
        ...

    def close(self) -> None:
        """Release the link. The runtime writes the neutral before it closes."""
        ...


# ---------------------------------------------------------------------------------------
# UDP
# ---------------------------------------------------------------------------------------


def parse_udp_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); ValueError naming the expected form."""
    parsed = urlparse(url)
    try:
        port = parsed.port
    except ValueError:
        port = None
    if parsed.scheme != "udp" or not parsed.hostname or port is None or not 0 < port < 65536:
        raise ValueError(
            f"--hardware {url!r}: expected udp://HOST:PORT with PORT in 1..65535 "
            "(e.g. udp://127.0.0.1:5005, the port `ehakit rig serve` printed)"
        )
    return parsed.hostname, port


class Transport(Protocol):
    """Datagrams to and from one rig: what :class:`FrameHardware` runs the protocol over."""

    def send(self, data: bytes) -> None:
        """Send one datagram (never blocks; a lost datagram is the protocol's business)."""
        ...

    def recv(self, until: float) -> bytes | None:
        """The next datagram received, waiting at most until clock time ``until`` [s];
        None if none came by then."""
        ...

    def close(self) -> None:
        """Release the link."""
        ...


class UdpTransport:
    """UDP datagrams to ``udp://HOST:PORT``, from a non-blocking socket on an ephemeral
    port (bound to 127.0.0.1 for a loopback rig). The socket is not connected, so a rig
    that went away shows up as silence, never as an exception."""

    def __init__(self, url: str, clock: Callable[[], float] = time.perf_counter):
        host, port = parse_udp_url(url)
        self.clock = clock
        try:
            self._addr = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except socket.gaierror as exc:
            raise ValueError(f"--hardware {url!r}: cannot resolve {host!r} ({exc})") from None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        local = "127.0.0.1" if self._addr[0].startswith("127.") else ""
        self._sock.bind((local, 0))
        self._sock.setblocking(False)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)

    def send(self, data: bytes) -> None:
        """Send one datagram to the rig."""
        self._sock.sendto(data, self._addr)

    def recv(self, until: float) -> bytes | None:
        """The next datagram, waiting until ``until`` [s, clock] at most."""
        sock, clock = self._sock, self.clock
        while True:
            try:
                return sock.recv(MAX_FRAME + 16)
            except BlockingIOError:
                # select() waits with µs resolution; a socket timeout would round up to 1 ms
                wait = until - clock()
                if wait <= 0 or not select.select((sock,), (), (), wait)[0]:
                    return None
            except OSError:  # e.g. an ICMP error surfacing on some platforms: no data
                return None

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class FrameHardware:
    """The frame protocol of docs/protocol.md over a :class:`Transport`. Each tick: a
    COMMAND with the REPLY flag (the read), then a COMMAND with the new pump speed (the
    write).

    :meth:`read` waits for the reply to its own request until ``until``; a reading that
    answers an earlier request (at most ``2·sample_time`` old, else it is stale) is
    returned with ``late=True``: the rig's I/O overran its period. ``clock`` [s] stamps
    the commands and ages the replies; it must be the loop's clock.
    """

    def __init__(
        self,
        transport: Transport,
        sample_time: float,
        *,
        clock: Callable[[], float] = time.perf_counter,
        url: str = "",
    ):
        self.transport = transport
        self.url = url
        self.sample_time = sample_time
        self.clock = clock
        self.receiver = Receiver(MEASUREMENT, max_age=2 * sample_time)
        self._seq = 0
        self._u = 0.0
        self._sent = [(-1, 0.0)] * 64  # (seq, send time) of recent commands, by seq % 64
        self.requests = 0
        self.late_replies = 0
        self.missing_replies = 0

    def _send(self, u: float, flags: int) -> int:
        seq = self._seq
        self._seq = (seq + 1) % SEQ_MOD
        now = self.clock()
        self._sent[seq % 64] = (seq, now)
        self.transport.send(encode_command(seq, int(now * 1e6), u, flags))
        return seq

    def read(self, until: float) -> Reading | None:
        """Request a reading and wait for it until ``until`` [s]; see the class notes."""
        want = self._send(self._u, REPLY)
        self.requests += 1
        recv, accept = self.transport.recv, self.receiver.accept
        best = None
        while True:
            data = recv(until)
            if data is None:
                break
            frame = accept(data, 0.0, self._age_of(data))
            if frame is None:
                continue
            best = frame
            if frame.payload[0] == want:
                break
        if best is None:
            self.missing_replies += 1
            return None
        echo, enc_seq, angle, p1, p2, _held, flags = best.payload
        late = echo != want
        self.late_replies += late
        if not flags & PRESSURE_VALID:
            p1 = p2 = NAN
        return Reading(angle, p1, p2, enc_seq, flags, late)

    def _age_of(self, data: bytes) -> float:
        """Age [s] of the command a measurement datagram answers (inf if unknown)."""
        if len(data) < HEADER.size + 4:
            return math.inf
        echo = int.from_bytes(data[HEADER.size : HEADER.size + 4], "little")
        seq, sent = self._sent[echo % 64]
        if echo == NO_ECHO or seq != echo:
            return math.inf
        return self.clock() - sent

    def write(self, u: float) -> None:
        """Send the new pump command [rad/s]; it is repeated in the next read request."""
        self._u = u
        self._send(u, 0)

    def health(self) -> dict[str, int]:
        """Frames accepted, rejected by reason, replies late and missing."""
        return {
            "requests": self.requests,
            "accepted": self.receiver.accepted,
            "late_replies": self.late_replies,
            "missing_replies": self.missing_replies,
            **{f"rejected_{k}": v for k, v in self.receiver.rejected.items()},
        }

    def close(self) -> None:
        """Close the link."""
        self.transport.close()


class UdpHardware(FrameHardware):
    """The frame protocol over UDP to ``udp://HOST:PORT`` (``ehakit rig serve``, or a
    microcontroller next to a real rig)."""

    def __init__(
        self,
        url: str,
        sample_time: float,
        *,
        clock: Callable[[], float] = time.perf_counter,
    ):
        super().__init__(UdpTransport(url, clock), sample_time, clock=clock, url=url)


# ---------------------------------------------------------------------------------------
# The truth plant in-process
# ---------------------------------------------------------------------------------------


@njit
def advance(x, u, p, ts, substeps):
    """Hold ``u`` [rad/s] through the driver and integrate the plant ``ts`` seconds."""
    hold(x, drive(x, u, p), p, ts / substeps, substeps)


class SimulatedHardware:
    """ehakit's truth plant behind :class:`Hardware` (noise-free encoder, no link).

    Each :meth:`write` advances the plant by one sample period with that command, so a
    dry run (a pacer with a fake clock) follows :func:`ehakit.simulate` exactly.
    """

    def __init__(self, rig: Rig, theta0: float, load_mass: float | None = None):
        plant = rig.plant if load_mass is None else dataclasses.replace(rig.plant, mass=load_mass)
        self._p = pack_plant(plant)
        self._counts = float(rig.sensor.counts_per_rev)
        self._ts = rig.timing.sample_time
        self._substeps = int(rig.timing.substeps)
        self.state = initial_state(plant, theta0)
        self._n = 0

    def read(self, until: float = math.inf) -> Reading:
        """The quantised encoder angle [rad] now."""
        self._n += 1
        return Reading(self.read_angle(), NAN, NAN, self._n, 0, False)

    def read_angle(self) -> float:
        """Quantised encoder angle [rad] (the old ``ehakit.realtime`` interface)."""
        return float(measure(self.state[0], 0.0, self._counts))

    def write(self, u: float) -> None:
        """Apply ``u`` [rad/s] for one sample period."""
        advance(self.state, float(u), self._p, self._ts, self._substeps)

    write_command = write

    def health(self) -> dict[str, int]:
        """No link: nothing to count."""
        return {}

    def close(self) -> None:
        """Nothing to release."""


# ---------------------------------------------------------------------------------------
# Template for a real rig
# ---------------------------------------------------------------------------------------


class DaqRig:
    """A real rig on a DAQ or serial link: an encoder counter in, an analog driver out.

    This is the template to adapt; it runs as is when you can give it two functions:

    - ``read_counts() -> int``: the encoder counter (x4 decoded), e.g. a DAQ counter
      channel read or one "read counter" transaction on a serial link to a microcontroller.
      Raise ``OSError`` (or return None) on a failed read: the tick then has no reading,
      and the link watchdog faults after ``link_timeout``.
    - ``write_volts(v: float)``: the driver's analog input, e.g. a DAQ analog output.

    The voltage is mid-scale at rest, as the MD03 driver in analog mode wants (0 V full
    reverse, ``v_stop`` stop, ``2·v_stop`` full forward), so a pump speed ``u`` [rad/s]
    becomes ``v_stop + v_span·u/u_max``. A DAQ that outputs 0 V when the host dies drives
    that driver full reverse: the hardware must cut the driver (e-stop, STO) on a
    host watchdog; no software layer can stop a dead output.

    To support another rig: copy this class, keep the three methods and their contracts
    (``read`` never blocks past ``until``, ``write`` is quick, ``health`` is counters),
    and run it with :func:`ehakit.runtime.runner.run`. Pressure sensors go into
    ``Reading.p1/p2`` [Pa abs] (NaN when absent) to enable the supervisor's pressure limit.
    """

    def __init__(
        self,
        read_counts: Callable[[], int | None],
        write_volts: Callable[[float], None],
        *,
        counts_per_rev: int,
        u_max: float,
        zero_counts: int = 0,
        v_stop: float = 2.5,
        v_span: float = 2.5,
    ):
        if counts_per_rev <= 0 or not u_max > 0:
            raise ValueError("counts_per_rev must be > 0 and u_max > 0 rad/s")
        self._read_counts = read_counts
        self._write_volts = write_volts
        self._rad_per_count = 2.0 * math.pi / counts_per_rev
        self._zero = zero_counts
        self._v_stop, self._v_span, self._u_max = v_stop, v_span, u_max
        self._n = 0
        self.failed_reads = 0

    def read(self, until: float) -> Reading | None:
        """One counter read; the angle is (counts - zero)·2π/counts_per_rev [rad]."""
        try:
            counts = self._read_counts()
        except OSError:
            counts = None
        if counts is None:
            self.failed_reads += 1
            return None
        self._n += 1
        return Reading((counts - self._zero) * self._rad_per_count, NAN, NAN, self._n, 0, False)

    def volts(self, u: float) -> float:
        """Driver input [V] for pump speed ``u`` [rad/s], clamped to the driver's range."""
        s = min(max(u / self._u_max, -1.0), 1.0)
        return self._v_stop + self._v_span * s

    def write(self, u: float) -> None:
        """Write the driver voltage for ``u`` [rad/s]."""
        self._write_volts(self.volts(u))

    def health(self) -> dict[str, int]:
        """Reads done and failed."""
        return {"reads": self._n, "failed_reads": self.failed_reads}

    def close(self) -> None:
        """Leave the driver at its stop voltage."""
        self._write_volts(self._v_stop)


__all__ = [
    "ENCODER_ERROR",
    "DaqRig",
    "FrameHardware",
    "Hardware",
    "SimulatedHardware",
    "Transport",
    "UdpHardware",
    "UdpTransport",
    "advance",
    "parse_udp_url",
]
