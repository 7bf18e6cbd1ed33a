"""A simulated Xsens MTi that speaks the real Xbus protocol over a pseudo-terminal.

``SimulatedMTi(name, settings, motion)`` creates a pty with a stable path (``.path``) and runs the
device on its own thread: it answers configuration messages as a device does (acks, Error
messages for bad requests, its device id, product code, firmware, Configuration), streams MTData2
at the configured rate from a motion source (see ``devices.sim.motion``; a still sensor by
default; ``set_motion`` swaps it while streaming), keeps its own clock (``DeviceClock``: offset,
drift in ppm), delivers bytes immediately or in FTDI-like bursts with latency spikes, and injects
faults on request. ``truth()`` returns, per sample taken, the true host time and what was sent.
With SyncIn set to TriggerIndication (SetSyncSettings) it also sends a TriggerIn1 packet with
each pulse's exact device time (``devices.sim.trigger``).

Everything is built from ``devices.xbus``: no second protocol implementation lives here.
"""

from __future__ import annotations

import collections
import contextlib
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from devices.sim.clock import DeviceClock
from devices.sim.faults import SimSettings, TruthLog
from devices.sim.motion import MotionSource, as_motion_source
from devices.sim.protocol import DeviceProtocol
from devices.sim.pty_link import PtyLink
from devices.sim.trigger import encode_frames, trigger_indications, trigger_polarity
from devices.xbus import StatusWord

__all__ = ["SimulatedMTi"]

_SECOND_NS = 1_000_000_000


class SimulatedMTi:
    """One simulated device on its own pty. Use as a context manager or call ``close``."""

    def __init__(
        self,
        name: str = "mti",
        settings: SimSettings | None = None,
        motion: MotionSource | None = None,
        *,
        folder: str | None = None,
        start: bool = True,
        link: Any = None,
        clock: Callable[[], float] | None = None,
    ):
        self.name = name
        self.settings = settings or SimSettings()
        self._motion = as_motion_source(motion)
        self._rng = np.random.default_rng(self.settings.seed)
        #: the port: a pty (default) or an in-memory ``devices.sim.loop.LoopLink``
        self.link = link if link is not None else PtyLink(name, folder)
        #: host time in seconds: ``time.monotonic`` or a ``devices.sim.loop.VirtualClock``
        self.now: Callable[[], float] = clock or time.monotonic
        self.proto = self._new_protocol()
        self.truth_log = TruthLog()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._out_acc = bytearray()  # bytes produced since the last burst release
        self._out_queue: collections.deque[tuple[float, bytearray]] = collections.deque()
        self._pending = 0  # bytes waiting in _out_queue
        self._next_release = 0.0
        self._last_release = 0.0
        self._stall_until = 0.0
        self._corrupt_pending = 0
        self._drop_pending = 0
        self._reconnect_at: float | None = None
        self._reboot_on_reconnect = False
        self._schedule = sorted(self.settings.schedule, key=lambda s: s[0])
        self._measure_t0: float | None = None
        self.stats: dict[str, int] = collections.defaultdict(int)
        self._boot(self.now())
        if start:
            self.start()

    # ------------------------------------------------------------------ control
    @property
    def path(self) -> str:
        """Stable path of the port (a symlink to the current pty slave)."""
        return self.link.path

    @property
    def clock(self) -> DeviceClock:
        return self.proto.clock

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"sim-{self.name}", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.link.close()

    def __enter__(self) -> SimulatedMTi:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_motion(self, motion: MotionSource | None) -> None:
        """Swap what the sensor feels; takes effect at the next block of samples."""
        with self._lock:
            self._motion = as_motion_source(motion)

    @property
    def motion(self) -> MotionSource:
        return self._motion

    def corrupt(self, n_bytes: int = 1) -> None:
        """Corrupt the next ``n_bytes`` bytes of frame data (one byte in each of the next
        ``n_bytes`` frames); counted in ``stats['corrupted_bytes']``."""
        with self._lock:
            self._corrupt_pending += int(n_bytes)

    def drop_frames(self, n: int = 1) -> None:
        """Do not send the next ``n`` samples (their counters are skipped: a gap)."""
        with self._lock:
            self._drop_pending += int(n)

    def stall(self, seconds: float) -> None:
        """Hold every byte for ``seconds`` (samples are still taken, then arrive at once)."""
        with self._lock:
            self._stall_until = self.now() + seconds

    def disconnect(self, duration_s: float | None = None, *, reboot: bool = False) -> None:
        """Unplug the port; samples taken meanwhile are lost. With ``duration_s`` it comes back
        by itself; ``reboot`` makes it boot again on reconnect (clock and counter restart)."""
        with self._lock:
            self.link.disconnect()
            self._out_acc.clear()
            self._out_queue.clear()
            self._pending = 0
            self._reboot_on_reconnect = reboot
            self._reconnect_at = None if duration_s is None else self.now() + duration_s
            self.stats["disconnects"] += 1

    def reconnect(self) -> None:
        """Plug the port back in (same path)."""
        with self._lock:
            self._reconnect_at = None
            self.link.connect()
            if self._reboot_on_reconnect:
                self._boot(self.now())

    def truth(self) -> dict[str, np.ndarray]:
        """Ground truth per sample taken (see ``TruthLog``)."""
        with self._lock:
            return self.truth_log.arrays()

    # ------------------------------------------------------------------ internals
    def _new_protocol(self) -> DeviceProtocol:
        """The message handling of this device (``devices.sim.master`` gives a bus master's)."""
        return DeviceProtocol(self.settings)

    def _boot(self, now: float) -> None:
        out = self.proto.boot(now)
        self._emit(out, now)

    def _emit(self, data: bytes, now: float) -> None:
        if not data or not self.link.connected:
            return
        if self.settings.burst_ms > 0:
            self._out_acc += data
        else:
            self._queue(now, bytearray(data))

    def _queue(self, release: float, data: bytearray) -> None:
        release = max(release, self._last_release, self._stall_until)
        self._last_release = release
        self._out_queue.append((release, data))
        self._pending += len(data)
        while self._pending > self.settings.buffer_limit and self._out_queue:
            _, dropped = self._out_queue.popleft()
            self._pending -= len(dropped)
            self.stats["overflow_bytes"] += len(dropped)

    def step(self) -> None:
        """One step of the device at the current host time: read what the host sent, answer,
        take the samples that are due, release and deliver bytes. The device thread calls it
        every 1-4 ms; with a virtual clock (``start=False``) whoever advances the clock does."""
        with self._lock:
            self._step(self.now())

    def _run(self) -> None:
        s = self.settings
        while not self._stop.is_set():
            self.step()
            interval = 0.001 if s.burst_ms <= 0 else min(0.004, s.burst_ms / 4000)
            self._stop.wait(interval)

    def _step(self, now: float) -> None:
        s = self.settings
        if not self.link.connected:
            if self._reconnect_at is not None and now >= self._reconnect_at:
                self.reconnect()
            else:
                self._take_samples(now, send=False)
                return
        # host -> device
        data = self.link.read()
        if data:
            self.stats["bytes_in"] += len(data)
            baud_ok = self.link.baud() in (None, self.proto.baud)
            if baud_ok:
                self._emit(self.proto.receive(data, now), now)
        # scheduled faults
        if self.proto.measuring and self._measure_t0 is None:
            self._measure_t0 = now
        while self._schedule and self._measure_t0 is not None:
            t_at, action, arg = self._schedule[0]
            if now - self._measure_t0 < t_at:
                break
            self._schedule.pop(0)
            self._apply(action, arg)
            if not self.link.connected:
                return
        self._emit(self.proto.timers(now), now)
        self._take_samples(now, send=True)
        # bursts: the FTDI latency timer releases what accumulated
        if s.burst_ms > 0 and now >= self._next_release:
            if self._out_acc:
                release = now
                if s.spike_prob > 0 and self._rng.random() < s.spike_prob:
                    release += self._rng.uniform(0, s.spike_max_ms / 1000)
                self._queue(release, self._out_acc)
                self._out_acc = bytearray()
            jitter = self._rng.uniform(0, s.burst_jitter_ms) if s.burst_jitter_ms > 0 else 0.0
            self._next_release = now + (s.burst_ms + jitter) / 1000
        self._deliver(now)

    def _apply(self, action: str, arg: Any) -> None:
        if action == "corrupt":
            self.corrupt(int(arg or 1))
        elif action == "drop":
            self.drop_frames(int(arg or 1))
        elif action == "stall":
            self.stall(float(arg or 1.0))
        elif action == "disconnect":
            self.disconnect(float(arg or 1.0))
        elif action == "reboot":  # unplugged for arg s, then it boots again (clock restarts)
            self.disconnect(float(arg or 1.0), reboot=True)
        else:
            raise ValueError(f"unknown simulated fault {action!r}")

    def _deliver(self, now: float) -> None:
        if now < self._stall_until:
            return
        baud_ok = self.link.baud() in (None, self.proto.baud)
        while self._out_queue and self._out_queue[0][0] <= now:
            _, data = self._out_queue[0]
            if not baud_ok:  # what a host at the wrong baud rate receives: noise
                data = bytearray(self._rng.integers(0, 256, len(data), dtype=np.uint8).tobytes())
                self._out_queue[0] = (0.0, data)
            n = self.link.write(data)
            self.stats["bytes_out"] += n
            self._pending -= n
            if n < len(data):
                del data[:n]
                break
            self._out_queue.popleft()

    def _due_samples(self, now: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Device times (s) and counters of the samples taken since the last step, or None
        when not measuring or none is due."""
        p = self.proto
        if not p.measuring or p.never:
            return None
        t_dev, counters = p.due_samples(now)
        return (t_dev, counters) if len(t_dev) else None

    def _sent_mask(self, n: int, send: bool) -> np.ndarray:
        """Which of the ``n`` samples just taken go out: none while unplugged (counted as lost),
        else all but the drops still pending (counted as dropped)."""
        sent = np.full(n, send)
        if send and self._drop_pending:
            k = min(self._drop_pending, n)
            sent[:k] = False
            self._drop_pending -= k
            self.stats["dropped_frames"] += k
        if not send:
            self.stats["lost_frames"] += n
        return sent

    def _take_samples(self, now: float, *, send: bool) -> None:
        due = self._due_samples(now)
        if due is None:
            return
        p = self.proto
        t_dev, counters = due
        n = len(t_dev)
        host_s = p.clock.host_time_of(t_dev)
        motion = self._motion.sample(t_dev)
        sent = self._sent_mask(n, send)
        self.truth_log.add(
            counter=counters.astype(np.int64),
            t_host_ns=np.rint(host_s * _SECOND_NS).astype(np.int64),
            device_s=t_dev,
            sent=sent,
            acc=np.asarray(motion.acc, dtype=np.float64),
            gyr=np.asarray(motion.gyr, dtype=np.float64),
        )
        if not sent.any():
            return
        marks = self._sync_marks(t_dev, host_s)
        fields = p.frame_fields(
            t_dev[sent], counters[sent], motion, sent, None if marks is None else marks[sent]
        )
        trig = self._trigger_in(counters)
        data, starts = encode_frames(
            fields, None if trig is None else (trig[0][sent], trig[1][sent]), p.number_format
        )
        frames = bytearray(data)
        if self._corrupt_pending:
            ends = np.append(starts[1:], len(frames))
            k = min(self._corrupt_pending, int(sent.sum()))
            for i in range(k):  # one byte in each of the first k frames, inside the payload
                frame_len = int(ends[i] - starts[i])
                pos = int(starts[i]) + 4 + int(self._rng.integers(0, frame_len - 5))
                frames[pos] ^= 0x5A
            self._corrupt_pending -= k
            self.stats["corrupted_bytes"] += k
        self.stats["frames_sent"] += int(sent.sum())
        self._emit(bytes(frames), now)

    def _sync_marks(self, t_dev: np.ndarray, host_s: np.ndarray) -> np.ndarray | None:
        """StatusWord SyncOut (bit 22) / SyncIn (bit 21) markers of a batch of samples."""
        s = self.settings
        prev = getattr(self, "_last_sample_host", None)
        self._last_sample_host = float(host_s[-1])
        period = self._sync_out_period_s()
        sync_in = s.sync_in is not None and (
            self.proto.sync_in_trigger or not self.proto.sync_configured
        )
        if period <= 0 and not sync_in:
            return None
        marks = np.zeros(len(t_dev), dtype=np.int64)
        if period > 0:
            marks[self._pulse_samples(t_dev)] |= StatusWord.SyncOut
        if sync_in:
            lo = host_s[0] - 1.0 / self.proto.rate_hz if prev is None else prev
            pulses = np.asarray(s.sync_in(lo, float(host_s[-1])), dtype=np.float64)
            k = np.searchsorted(host_s, pulses, side="left")  # first sample at/after a pulse
            marks[k[k < len(host_s)]] |= StatusWord.SyncIn
            self._sync_in_hits = (pulses, k)
        return marks

    def _trigger_in(self, counters: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """TriggerIn1 packets of the batch ``_sync_marks`` just saw (see ``devices.sim.trigger``):
        only with TriggerIndication set by SetSyncSettings; None without pulses."""
        hits, self._sync_in_hits = getattr(self, "_sync_in_hits", None), None
        polarity = trigger_polarity(self.proto.sync_settings)
        if hits is None or polarity is None or not len(hits[0]):
            return None
        pulses, rows = hits
        return trigger_indications(
            self.proto.clock.device_s(pulses),
            rows,
            counters,
            polarity=polarity,
            stf_wrap=self.settings.stf_wrap,
        )

    def _sync_out_period_s(self) -> float:
        """SyncOut pulse period (device s): from SetSyncSettings once received, else from
        ``SimSettings.sync_out_period_s``; 0 for none."""
        if self.proto.sync_configured:
            return self.proto.sync_out_period_s
        return max(0.0, self.settings.sync_out_period_s)

    def _pulse_samples(self, t_dev: np.ndarray) -> np.ndarray:
        period = self._sync_out_period_s()
        k = np.floor(np.asarray(t_dev) / period + 1e-9)
        kprev = np.floor((np.asarray(t_dev) - 1.0 / self.proto.rate_hz) / period + 1e-9)
        return np.flatnonzero(k != kprev)

    def sync_out_pulses(self, t0: float, t1: float) -> np.ndarray:
        """Host times (s) in (t0, t1] of this device's SyncOut pulses (its marked samples)."""
        clock, rate = self.proto.clock, self.proto.rate_hz
        if self._sync_out_period_s() <= 0 or not self.proto.measuring:
            return np.zeros(0)
        # no pulse before this measurement's first sample (the device was not emitting yet)
        k0 = max(math.floor(clock.device_s(t0) * rate) + 1, self.proto.first_k)
        k1 = math.floor(clock.device_s(t1) * rate)
        if k1 < k0:
            return np.zeros(0)
        t_dev = np.arange(k0, k1 + 1) / rate
        return clock.host_time_of(t_dev[self._pulse_samples(t_dev)])

    def status(self) -> dict[str, Any]:
        """A snapshot of the device state and counters."""
        with contextlib.suppress(Exception), self._lock:
            return {
                "name": self.name,
                "path": self.path,
                "connected": self.link.connected,
                "measuring": self.proto.measuring,
                "rate_hz": self.proto.rate_hz,
                **dict(self.stats),
            }
        return {}
