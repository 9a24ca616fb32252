"""A shared-memory channel between the control loop and the dashboard's own process.

One :class:`multiprocessing.shared_memory.SharedMemory` block holds three things, each
with one writer and no locks, so neither side ever waits for the other:

- a ring of log rows (the loop writes one per tick, :meth:`LiveChannel.push`; the page's
  process reads what is new, :meth:`LiveChannel.rows_since`). A row is written before the
  row counter that publishes it; a reader keeps only rows the writer cannot have
  overwritten while it copied them;
- the loop's latest status as JSON behind a sequence lock (:meth:`set_status` /
  :meth:`status`): odd while being written, so a reader retries a torn copy;
- operator commands from the page (:meth:`send` / :meth:`poll`): each slot carries its
  own sequence number, so the loop takes a command only once it is completely written.

The loop's side costs one ``struct.pack_into`` per tick and one JSON encoding every
status period; the page's server, its websocket pushes and their JSON run in another
process (:mod:`ehakit.runtime.dashboard.server`) and cannot hold the loop's GIL.
"""

from __future__ import annotations

import contextlib
import json
import struct
from multiprocessing import shared_memory

import numpy as np

#: Row layout: the log's columns without p1/p2 (:data:`ehakit.runtime.log.COLUMNS`).
FIELDS = (
    "k", "t", "ref", "y", "u", "u_ctrl", "state", "skipped", "lateness_ms", "wake_ms", "send_ms",
)  # fmt: skip
COMMANDS = ("arm", "stop", "reset")
CMD_SLOTS = 64
STATUS_BYTES = 1 << 16
# int64 header slots
ROWS, STATUS_SEQ, STATUS_LEN, CMDS, ENDED, HEADER_SLOTS = 0, 1, 2, 3, 4, 8
_I64 = struct.Struct("<q")
_ROW = struct.Struct(f"<{len(FIELDS)}d")


class LiveChannel:
    """The shared block; :meth:`create` it in the control process, :meth:`attach` to it by
    :attr:`name` in the page's process. ``capacity`` rows are kept (16 s at 1 kHz)."""

    def __init__(self, shm: shared_memory.SharedMemory, capacity: int, owner: bool):
        self.shm = shm
        self.name = shm.name
        self.capacity = capacity
        self.owner = owner
        buf = shm.buf
        self._buf = buf
        self._header = np.ndarray((HEADER_SLOTS,), np.int64, buf, 0)
        self._slots = np.ndarray((CMD_SLOTS,), np.int64, buf, HEADER_SLOTS * 8)
        self._rows_at = (HEADER_SLOTS + CMD_SLOTS) * 8
        self._rows = np.ndarray((capacity, len(FIELDS)), np.float64, buf, self._rows_at)
        self._status_at = self._rows_at + capacity * _ROW.size
        self._n = 0  # rows pushed (the loop's side)
        self._taken = 0  # commands taken (the loop's side)

    @classmethod
    def create(cls, capacity: int = 1 << 14) -> LiveChannel:
        """A new zeroed block (the control process owns and unlinks it)."""
        size = (HEADER_SLOTS + CMD_SLOTS) * 8 + capacity * _ROW.size + STATUS_BYTES
        shm = shared_memory.SharedMemory(create=True, size=size)
        shm.buf[:size] = bytes(size)
        return cls(shm, capacity, owner=True)

    @classmethod
    def attach(cls, name: str, capacity: int = 1 << 14, other_process: bool = True) -> LiveChannel:
        """The block ``name`` created by :meth:`create` (whose caller stays its owner);
        ``other_process`` False when attaching in the creator's own process (tests)."""
        shm = shared_memory.SharedMemory(name=name)
        if other_process:
            # Python < 3.13 registers an attached block with this process's resource
            # tracker, which would unlink it (and warn) when this process exits.
            from multiprocessing import resource_tracker

            with contextlib.suppress(AttributeError, KeyError):
                resource_tracker.unregister(shm._name, "shared_memory")
        return cls(shm, capacity, owner=False)

    # -- the loop's side ------------------------------------------------------------------

    def push(self, *row: float) -> None:
        """One log row (the :data:`FIELDS`, in order); never blocks."""
        n = self._n
        _ROW.pack_into(self._buf, self._rows_at + (n % self.capacity) * _ROW.size, *row)
        self._n = n + 1
        _I64.pack_into(self._buf, ROWS * 8, n + 1)

    def set_status(self, info: dict) -> None:
        """Publish the loop's status (JSON-able; cut to fit :data:`STATUS_BYTES`)."""
        data = json.dumps(info, default=str).encode()
        if len(data) > STATUS_BYTES:  # only a very long list of faults gets there
            info = {**info, "faults": info.get("faults", [])[-20:], "faults_cut": True}
            data = json.dumps(info, default=str).encode()[:STATUS_BYTES]
        h = self._header
        h[STATUS_SEQ] += 1  # odd: being written
        self._buf[self._status_at : self._status_at + len(data)] = data
        h[STATUS_LEN] = len(data)
        h[STATUS_SEQ] += 1

    def poll(self) -> list[str]:
        """Commands the page sent since the last call (the loop calls it every tick)."""
        written = int(self._header[CMDS])
        if written == self._taken:
            return []
        out = []
        while self._taken < written:
            j = self._taken
            v = int(self._slots[j % CMD_SLOTS])
            if v >> 8 != j + 1:  # not completely written yet: next tick
                break
            code = v & 0xFF
            if code < len(COMMANDS):
                out.append(COMMANDS[code])
            self._taken = j + 1
        return out

    def end(self) -> None:
        """Tell the page's process the run is over (it pushes the last status and exits)."""
        self._header[ENDED] = 1

    # -- the page's side ------------------------------------------------------------------

    def rows_since(self, seen: int) -> tuple[int, np.ndarray]:
        """``(total, rows)``: the rows pushed after the first ``seen`` (at most the last
        ``capacity - 1``), as an array of :data:`FIELDS` columns, and the total pushed."""
        n1 = int(self._header[ROWS])
        lo = max(seen, n1 - self.capacity + 1)
        if lo >= n1:
            return n1, np.zeros((0, len(FIELDS)))
        idx = np.arange(lo, n1) % self.capacity
        rows = self._rows[idx]  # a copy (fancy indexing)
        n2 = int(self._header[ROWS])  # rows <= n2 - capacity may have been overwritten
        keep = np.arange(lo, n1) > n2 - self.capacity
        return n1, rows[keep]

    def status(self) -> dict | None:
        """The loop's latest status, or None before the first one."""
        for _ in range(100):
            s1 = int(self._header[STATUS_SEQ])
            if s1 == 0:
                return None
            if s1 % 2:
                continue
            n = int(self._header[STATUS_LEN])
            data = bytes(self._buf[self._status_at : self._status_at + n])
            if int(self._header[STATUS_SEQ]) == s1:
                try:
                    return json.loads(data)
                except ValueError:
                    return None
        return None

    def send(self, command: str) -> None:
        """Queue an operator command for the loop (one writer: the page's server)."""
        if command not in COMMANDS:
            return
        j = int(self._header[CMDS])
        self._slots[j % CMD_SLOTS] = ((j + 1) << 8) | COMMANDS.index(command)
        self._header[CMDS] = j + 1

    @property
    def ended(self) -> bool:
        """Has the loop said the run is over?"""
        return bool(self._header[ENDED])

    def close(self) -> None:
        """Detach; the owner also unlinks the block."""
        self._header = self._slots = self._rows = None
        self._buf = None
        self.shm.close()
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                self.shm.unlink()
