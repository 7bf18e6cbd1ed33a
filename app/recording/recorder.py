"""The recording loop: devices -> raw logs, live status, disconnects and reconnects.

``Recorder(writer, devices)`` polls every device about every 20 ms, appends what each read
returned to that device's raw log (bytes exactly as received plus their receive times), fsyncs
every 0.5 s, and keeps live counters per device (frames, rate, gaps of PacketCounter, bad bytes,
silence). A device that disconnects is reported by name and retried in the background (every
0.5 s) while the others keep recording; the disconnect and the reconnect are events in
``session.json``. A write error (full disk, file-size limit, unwritable folder) raises
``RecordingStopped`` with a one-line message; everything written before stays readable.
A device whose data end (a replay at the end of its file: ``DeviceFinished``) is done, not
disconnected: an ``end`` event is stored, and once every device is done ``run`` returns and
``ended`` is True, so the recording ends cleanly with everything they sent.

Time (polling, fsync, status, silence, reconnect retries) is ``clock``'s
(``app.recording.clock``): the machine's clock by default, a virtual clock in tests.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from app.recording.clock import SYSTEM_CLOCK, Clock
from app.recording.session_writer import SessionWriter
from devices.base import Batch, Device
from devices.errors import DeviceDisconnected, DeviceError, DeviceFinished

__all__ = ["DeviceStatus", "Recorder", "RecordingStopped"]

_POLL_S = 0.02
_FSYNC_S = 0.5
_SILENT_S = 1.0


class RecordingStopped(Exception):
    """Writing failed; the message says what, where, and that the data so far are kept."""


@dataclass
class DeviceStatus:
    """Live counters of one device (for the status line and the end summary)."""

    segment: str
    name: str
    frames: int = 0
    gaps: int = 0
    bad_bytes: int = 0
    bytes: int = 0
    last_counter: int | None = None
    last_data_mono: float = 0.0  #: host monotonic s of the last data (the recorder's clock)
    connected: bool = True
    finished: bool = False
    disconnects: int = 0
    rate_hz: float = 0.0
    _rate_frames: int = 0
    _rate_t: float = 0.0

    def line(self, now: float) -> str:
        """The device's part of the status line at host monotonic time ``now`` (s)."""
        state = "DISCONNECTED" if not self.connected else ""
        if self.finished:
            state = "ENDED"
        silent = now - self.last_data_mono
        if self.connected and not self.finished and silent > _SILENT_S:
            state = f"SILENT {silent:.0f}s"
        return (
            f"{self.segment}: {self.rate_hz:6.1f} Hz {self.frames:8d} frames "
            f"{self.gaps} gaps {self.bad_bytes} bad bytes {state}".rstrip()
        )


class Recorder:
    """Records ``devices`` (segment -> started Device) into ``writer``'s session."""

    def __init__(
        self,
        writer: SessionWriter,
        devices: dict[str, Device],
        *,
        status_out: TextIO | str | None = "stderr",
        status_every_s: float = 0.5,
        on_event: Callable[[str], None] | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ):
        """``clock``: host time of the polling, status and reconnects (default the machine's;
        the session writer's and the devices' receive times must be on the same clock). The
        thread that makes the recorder runs it: it holds the clock (``Clock.hold``), so make
        the recorder before starting the devices."""
        self.writer = writer
        self.devices = devices
        self.clock = clock
        clock.hold()
        now = self._now()
        self.status = {
            seg: DeviceStatus(seg, dev.name, last_data_mono=now, _rate_t=now)
            for seg, dev in devices.items()
        }
        # "stderr": sys.stderr as it is now (not as it was when this module was imported)
        self.status_out = sys.stderr if status_out == "stderr" else status_out
        self.status_every_s = status_every_s
        self._tty = bool(self.status_out is not None and self.status_out.isatty())
        self._last_status = 0.0
        self._last_line = now
        self._last_sync = now
        self._reconnecting: dict[str, threading.Thread] = {}
        self._lock = threading.Lock()
        self._stop_reconnect = threading.Event()
        self.on_event = on_event or self._print_event
        self._trial: tuple[str, float] | None = None  # (name, monotonic start) while one runs

    def _now(self) -> float:
        """Host monotonic time (s) of ``clock``."""
        return self.clock.monotonic_ns() / 1e9

    def trial_started(self, name: str) -> None:
        """Show the trial's name and elapsed time in the status line from now on."""
        self._trial = (name, self._now())

    def trial_ended(self) -> None:
        if self._trial is not None:
            self._show_status(self._now(), force=True)  # its last elapsed time, also in a log
        self._trial = None

    # ---------------------------------------------------------------- output
    def _print_event(self, text: str) -> None:
        if self.status_out is not None:
            prefix = "\r\033[K" if self._tty else ""
            print(f"{prefix}{text}", file=self.status_out, flush=True)

    def status_line(self) -> str:
        """One line: the running trial and its elapsed time (m:ss.s), then every device."""
        now = self._now()
        devices = " | ".join(s.line(now) for s in self.status.values())
        if self._trial is None:
            return devices
        name, t0 = self._trial
        m, sec = divmod(now - t0, 60.0)
        return f"trial '{name}' {int(m)}:{sec:04.1f} | {devices}"

    def _show_status(self, now: float, force: bool = False) -> None:
        if self.status_out is None or (not force and now - self._last_status < self.status_every_s):
            return
        self._last_status = now
        for s in self.status.values():
            dt = now - s._rate_t
            if dt > 0:
                s.rate_hz = (s.frames - s._rate_frames) / dt
                s._rate_frames, s._rate_t = s.frames, now
        line = self.status_line()
        if self._tty:
            print(f"\r\033[K{line}", end="", file=self.status_out, flush=True)
        elif force or now - self._last_line >= 5.0:  # a log, not a live line: every 5 s
            self._last_line = now
            print(line, file=self.status_out, flush=True)

    # ---------------------------------------------------------------- loop
    @property
    def ended(self) -> bool:
        """Every device's data came to their end (replays at the end of their files)."""
        return all(s.finished for s in self.status.values())

    def run(self, duration_s: float | None, stop: threading.Event | None = None) -> None:
        """Record until ``duration_s`` elapsed or ``stop`` is set (Ctrl-C propagates)."""
        t_end = None if duration_s is None else self._now() + duration_s
        stop = stop or threading.Event()
        while not stop.is_set() and not self.ended:
            now = self._now()
            if t_end is not None and now >= t_end:
                break
            self.poll()
            self._show_status(self._now())
            self.clock.wait(_POLL_S, stop)
        self.poll()

    def poll(self) -> None:
        """Read every connected device once, write, fsync when due."""
        now = self._now()
        for seg, dev in self.devices.items():
            st = self.status[seg]
            if not st.connected or st.finished:
                continue
            try:
                batches = dev.read(0.0)
            except DeviceFinished as exc:
                self._finished(seg, str(exc))
                continue
            except DeviceDisconnected as exc:
                self._lost(seg, str(exc))
                continue
            if batches:
                self._write(seg, batches)
                st.last_data_mono = now
        if now - self._last_sync >= _FSYNC_S:
            try:
                self.writer.sync()
            except OSError as exc:
                raise self._stopped(exc) from exc
            self._last_sync = now

    def _stopped(self, exc: OSError) -> RecordingStopped:
        where = getattr(exc, "filename", None) or self.writer.folder
        return RecordingStopped(
            f"recording stopped: cannot write {where}: {exc.strerror or exc}; "
            f"everything recorded until now is kept in {self.writer.folder}"
        )

    def _write(self, seg: str, batches: list[Batch]) -> None:
        try:
            self.writer.logs[seg].append([(b.data, b.t_host_ns) for b in batches])
        except OSError as exc:
            raise self._stopped(exc) from exc
        st = self.status[seg]
        for b in batches:
            st.bytes += len(b.data)
            dec = b.samples
            if dec is None:
                continue
            st.bad_bytes += int(dec.bad_bytes)
            if not dec.devices:
                continue
            # a master's frame gives one row per sensor (bus id): count frames and gaps once
            smp = dec.devices[min(dec.devices)]
            st.frames += len(smp)
            c = smp.packet_counter_raw[smp.packet_counter_raw >= 0]
            if not c.size:
                continue
            prev = c[0] - 1 if st.last_counter is None else st.last_counter
            steps = np.diff(np.concatenate(([prev], c))) & 0xFFFF
            st.gaps += int(np.count_nonzero(steps != 1))
            st.last_counter = int(c[-1])

    def _store_event(self, seg: str, kind: str, reason: str) -> None:
        try:
            self.writer.add_event(seg, kind, reason=reason)
        except OSError as exc:
            raise self._stopped(exc) from exc

    def _finished(self, seg: str, reason: str) -> None:
        self.status[seg].finished = True
        self._store_event(seg, "end", reason)
        self.on_event(f"armtrack: device {seg}: {reason.split(': ', 1)[-1]}")

    # ---------------------------------------------------------------- reconnects
    def _lost(self, seg: str, reason: str) -> None:
        st = self.status[seg]
        st.connected = False
        st.disconnects += 1
        st.last_counter = None
        self._store_event(seg, "disconnect", reason)
        self.on_event(f"armtrack: warning: device {seg} ({st.name}) disconnected; reconnecting")
        t = threading.Thread(target=self._reconnect, args=(seg,), daemon=True)
        self._reconnecting[seg] = t
        t.start()

    def _reconnect(self, seg: str) -> None:
        dev = self.devices[seg]
        while not self._stop_reconnect.is_set():
            try:
                ok = dev.reconnect()
            except DeviceError:
                ok = False
            if ok:
                with self._lock:
                    header = dev.header
                    if header:  # the new Configuration message, as the device sent it
                        try:
                            t_ns = self.clock.monotonic_ns()
                            self.writer.logs[seg].append([(header, t_ns)])
                        except OSError:
                            pass
                    with contextlib.suppress(OSError):  # the main loop reports write errors
                        self.writer.add_event(seg, "reconnect")
                    st = self.status[seg]
                    st.last_data_mono = self._now()
                    st.connected = True
                self.on_event(f"armtrack: device {seg} ({st.name}) reconnected")
                return
            self.clock.wait(0.5, self._stop_reconnect)

    def close(self) -> None:
        """Stop reconnect attempts (devices are closed by their owner)."""
        self._stop_reconnect.set()
        for t in self._reconnecting.values():
            t.join(timeout=3)
        if self.status_out is not None and self._tty:
            print(file=self.status_out)
