"""A virtual clock and an in-memory link for the device simulator (like pyserial's ``loop://``).

Over a pseudo-terminal the simulator runs in real time on its own thread, so what a test sees
depends on the machine's load. Here nothing is real: a ``VirtualClock`` is the host's monotonic
clock for the simulators *and* the devices that read them, and it only moves when the host side
waits for data. ``LoopTransport.read(timeout)`` (the host side, what ``XsensDevice`` reads) takes
what the device delivered; when nothing is there it advances the clock by one tick (default
1 ms, never past the read's timeout) and steps every simulator attached to the clock, until data
arrive or the timeout has passed in virtual time (held: the holder's ``run_until`` moves it
and the reader waits for it). So a minute of streaming takes as long as the
computation does (a few seconds), receive times are exactly the simulated release times (burst
and spike delays of ``SimSettings`` included, no OS scheduling), and the same seed gives the same
bytes and times on any machine::

    clock = VirtualClock()
    dev = open_loop_device("upper", SimSettings(drift_ppm=35, burst_ms=16), clock=clock)
    dev.configure(StreamConfig(rate_hz=100))
    clock.hold()                  # from here on only this thread moves time, and it waits for
    dev.start()                   # the reader thread at every tick: the result does not
    clock.run_for(60.0)           # depend on how the threads are scheduled
    batches = dev.read(0.0)       # everything delivered in that minute
    dev.simulator.truth()         # true host time of every sample

Times are seconds (``now``) or ns (``now_ns``) of the virtual clock, which starts at ``t0_s``.
The protocol, clock, delivery and faults are the simulator's own (``devices.sim.mti``): only the
port and the passing of time are replaced. The recorder and the session writer take the same
clock (``Recorder(..., clock=clock)``, ``SessionWriter(..., clock=clock)``): a test then records
several devices, their disconnects and reconnects, in virtual time (docs/developer/testing.md).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from devices.plugins.xbus_master import XbusMasterDevice
from devices.plugins.xsens_device import XsensDevice
from devices.sim.faults import SimSettings
from devices.sim.master import SimulatedMaster
from devices.sim.motion import MotionSource
from devices.sim.mti import SimulatedMTi

__all__ = ["LoopLink", "LoopTransport", "VirtualClock", "open_loop_device"]


class _Parked:
    """A thread waiting on a held clock: until ``t_wake`` (s) or until ``ready()`` is true."""

    __slots__ = ("ready", "t_wake", "thread", "transport")

    def __init__(self, t_wake: float, ready: Callable[[], bool] | None, transport: Any) -> None:
        self.thread = threading.current_thread()
        self.t_wake = t_wake
        self.ready = ready
        self.transport = transport


class VirtualClock:
    """Host time that moves only when told; steps the attached simulators when it does.

    Free-running (the default, and while a device is opened and configured in the caller's
    thread): every ``LoopTransport.read`` that waits for data moves the clock. Once a device's
    reader thread runs, call ``hold()``: from then on only the thread that called it (the
    *holder*: the test, or a recorder's loop) moves time, with ``run_until(t)`` /
    ``run_for(dt)`` / ``wait(dt)``, one tick at a time. Every other thread that waits on the
    clock (a device's reader thread in ``LoopTransport.read``, a recorder's reconnect thread in
    ``wait``) parks until its data or its time has come; before each tick the holder waits until
    every such thread is parked again with nothing left to do at the current time (it has
    queued what it read, stamped with the current time). So any number of devices and threads
    see one host time, and the result does not depend on how the threads are scheduled. The
    holder itself runs free (``dev.stop()``, ``dev.reconnect()`` move the time as they wait).

    ``monotonic_ns``, ``time_ns`` and ``wait`` make it the clock of the recorder and the session
    writer too (``app.recording.clock.Clock``); its wall clock is ``wall0_ns`` (default: the
    machine's wall clock when it was made) at ``t0_s``.
    """

    def __init__(self, t0_s: float = 1000.0, tick_s: float = 0.001, *,
                 wall0_ns: int | None = None):  # fmt: skip
        self._t = float(t0_s)
        self._t0 = float(t0_s)
        self.wall0_ns = time.time_ns() if wall0_ns is None else int(wall0_ns)
        self.tick_s = float(tick_s)
        self._cond = threading.Condition(threading.RLock())
        self._sims: list[SimulatedMTi] = []
        self._transports: list[LoopTransport] = []
        self._held = False
        self._holder: int | None = None  # the thread that called hold(): it runs free
        self._threads: dict[int, threading.Thread] = {}  # every thread that parked while held
        self._parked: dict[int, _Parked] = {}
        self._orphans: dict[int, float] = {}  # id(transport) -> real time its data were seen

    def now(self) -> float:
        """Virtual host time, s."""
        return self._t

    def now_ns(self) -> int:
        """Virtual host time, ns (what ``time.monotonic_ns`` would give)."""
        return round(self._t * 1e9)

    monotonic_ns = now_ns

    def time_ns(self) -> int:
        """Virtual wall clock, ns since the epoch (what ``time.time_ns`` would give)."""
        return self.wall0_ns + round((self._t - self._t0) * 1e9)

    def attach(self, sim: SimulatedMTi) -> None:
        """Step ``sim`` at every advance from now on."""
        with self._cond:
            self._sims.append(sim)

    def _add_transport(self, transport: LoopTransport) -> None:
        with self._cond:
            self._transports.append(transport)

    def _drop_transport(self, transport: LoopTransport) -> None:
        with self._cond:
            if transport in self._transports:
                self._transports.remove(transport)

    def advance(self, dt_s: float) -> None:
        """Move time forward by ``dt_s`` (s, > 0) and step every attached simulator."""
        with self._cond:
            self._t += max(float(dt_s), 1e-9)
            for sim in self._sims:
                sim.step()
            self._cond.notify_all()

    @property
    def held(self) -> bool:
        return self._held

    def hold(self) -> None:
        """From now on only the calling thread moves time (``run_until``, ``run_for``,
        ``wait``); other threads waiting on the clock park until it does."""
        with self._cond:
            self._held = True
            self._holder = threading.get_ident()

    # ---------------------------------------------------------------- the holder's side
    def _quiet(self) -> bool:
        """Every other thread parked, none with its data or time come, no data unclaimed."""
        for ident, th in list(self._threads.items()):
            if not th.is_alive():
                del self._threads[ident]
                self._parked.pop(ident, None)
                continue
            p = self._parked.get(ident)
            if p is None or self._t >= p.t_wake - 1e-12 or (p.ready is not None and p.ready()):
                return False
        claimed = {id(p.transport) for p in self._parked.values()}
        for tr in self._transports:
            key = id(tr)
            if key in claimed or not tr.has_data():
                self._orphans.pop(key, None)
                continue
            # data nobody waits for: a reader thread just started, or a port nobody reads
            # any more; give a reader one real second to claim it, then go on without
            first = self._orphans.setdefault(key, time.monotonic())
            if time.monotonic() - first < 1.0:
                return False
        return True

    def _settle(self, real_timeout_s: float) -> None:
        # in short slices: a thread that ends (a reader whose port vanished) notifies no one
        end = time.monotonic() + real_timeout_s
        while not self._cond.wait_for(self._quiet, 0.01):
            if time.monotonic() < end:
                continue
            busy = [th.name for i, th in self._threads.items() if i not in self._parked]
            raise RuntimeError(f"virtual clock at {self._t} s: threads still busy: {busy}")

    def run_until(self, t_s: float, *, real_timeout_s: float = 60.0) -> None:
        """Move time to ``t_s`` (s) tick by tick; returns once every other thread waiting on
        the clock has done what was due until then (RuntimeError if one stays busy for
        ``real_timeout_s`` real seconds). Needs ``hold()`` first, from this thread."""
        with self._cond:
            if not self._held:
                raise RuntimeError("VirtualClock.run_until needs hold() first")
            t_s = float(t_s)
            while True:
                self._settle(real_timeout_s)
                left = t_s - self._t
                if left <= 1e-12:
                    return
                step = min(self.tick_s, left)
                for tr in self._transports:  # wake up exactly when a delayed chunk is due
                    due = tr.next_due()
                    if due is not None:
                        step = min(step, max(due - self._t, 1e-9))
                self.advance(step)

    def run_for(self, dt_s: float, **kw: float) -> None:
        """``run_until(now + dt_s)``."""
        self.run_until(self._t + dt_s, **kw)

    # ---------------------------------------------------------------- everyone's side
    def _park(self, t_wake: float, ready: Callable[[], bool] | None, transport: Any,
              event: threading.Event | None) -> bool:  # fmt: skip
        """Park the calling (non-holder) thread of a held clock until ``t_wake``, ``ready()``
        or ``event``; False when it gave up after a moment of real time (to let the caller
        look at its stop flag)."""
        ident = threading.get_ident()
        p = _Parked(t_wake, ready, transport)
        self._threads[ident] = p.thread
        self._parked[ident] = p
        self._cond.notify_all()
        try:

            def due() -> bool:
                return (
                    self._t >= t_wake - 1e-12
                    or (ready is not None and ready())
                    or (event is not None and event.is_set())
                )

            return self._cond.wait_for(due, 0.05)
        finally:
            self._parked.pop(ident, None)

    def _free(self) -> bool:
        return not self._held or threading.get_ident() == self._holder

    def wait(self, seconds: float, event: threading.Event | None = None) -> bool:
        """Let ``seconds`` of virtual time pass (``threading.Event.wait`` on this clock):
        returns early, True, once ``event`` is set. The holder moves time (``run_for``); any
        other thread parks until the holder has got there."""
        with self._cond:
            t_wake = self._t + max(float(seconds), 0.0)
            if self._free():
                if self._held:
                    self.run_until(t_wake)
                else:
                    self.advance(max(float(seconds), 1e-9))
                return event is not None and event.is_set()
            while self._t < t_wake - 1e-12:
                if event is not None and event.is_set():
                    return True
                self._park(t_wake, None, None, event)
            return event is not None and event.is_set()


class LoopLink:
    """The simulator's side of an in-memory port (what ``PtyLink`` is over a pty).

    ``write`` (device -> host) and ``read`` (host -> device) move bytes between two buffers;
    ``disconnect`` unplugs it: the buffers are dropped and the host's next read fails, as when a
    serial port vanishes; ``connect`` plugs it back in.
    """

    def __init__(self, name: str):
        self.name = name
        self.path = f"loop://{name}"
        self._to_host = bytearray()
        self._to_device = bytearray()
        self._lock = threading.Lock()
        self._connected = True
        self.host_baud: int | None = None  #: set by the host side (``LoopTransport.set_baud``)
        self.generation = 0  #: incremented at every connect: a host opened before is stale

    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        with self._lock:
            if not self._connected:
                self._connected = True
                self.generation += 1

    def disconnect(self) -> None:
        with self._lock:
            self._connected = False
            self._to_host.clear()
            self._to_device.clear()

    def close(self) -> None:
        self.disconnect()

    def write(self, data: bytes | memoryview) -> int:
        """Device -> host; takes everything (the host buffer is unbounded)."""
        with self._lock:
            if not self._connected:
                return 0
            self._to_host += data
            return len(data)

    def read(self, size: int = 65536) -> bytes:
        """Host -> device bytes waiting, b"" when none."""
        with self._lock:
            out = bytes(self._to_device[:size])
            del self._to_device[:size]
            return out

    def baud(self) -> int | None:
        return self.host_baud

    # the host side (LoopTransport) ------------------------------------------------
    def host_write(self, data: bytes) -> None:
        with self._lock:
            if not self._connected:
                raise OSError(f"{self.path}: the port is gone")
            self._to_device += data

    def host_take(self) -> bytes:
        with self._lock:
            if not self._connected:
                raise OSError(f"{self.path}: the port is gone")
            out = bytes(self._to_host)
            self._to_host.clear()
            return out


class LoopTransport:
    """The host's side of a ``LoopLink``: the ``Transport`` that ``XsensDevice`` reads.

    ``read(timeout)`` returns what the device delivered; while nothing is there it advances
    ``clock`` by its tick (never beyond ``timeout``), which steps the simulators.
    """

    def __init__(
        self, link: LoopLink, clock: VirtualClock, *, os_delay_ms: float = 0.0, seed: int = 0
    ):
        self.link = link
        self.clock = clock
        self.name = link.path
        self.os_delay_s = float(os_delay_ms) / 1000
        self._rng = np.random.default_rng(seed)
        self._pending: list[tuple[float, bytes]] = []  # (host time it becomes readable, bytes)
        self._generation = link.generation
        if not link.connected:
            raise OSError(f"{link.path}: no such port (unplugged)")
        clock._add_transport(self)

    def _check(self) -> None:
        if self.link.generation != self._generation:
            raise OSError(f"{self.link.path}: the port was replugged; reopen it")

    def set_baud(self, baud: int) -> None:
        self.link.host_baud = int(baud)

    def write(self, data: bytes) -> None:
        self._check()
        self.link.host_write(data)

    def _take(self) -> bytes:
        """What the host can read now: everything delivered, or with ``os_delay_ms`` what was
        delivered an exponential delay (mean ``os_delay_ms``, the host's scheduling) ago."""
        data = self.link.host_take()
        if not self.os_delay_s:
            return data
        now = self.clock.now()
        if data:
            after = self._pending[-1][0] if self._pending else now
            self._pending.append((max(after, now + self._rng.exponential(self.os_delay_s)), data))
        ready = [d for t, d in self._pending if t <= now + 1e-12]
        self._pending = self._pending[len(ready) :]
        return b"".join(ready)

    def ready(self) -> bool:
        """Would ``read`` return now: data delivered (or a delayed chunk due), or the port
        gone? (The held clock's test for a parked reader.)"""
        link = self.link
        if not link.connected or link.generation != self._generation or link._to_host:
            return True
        return bool(self._pending) and self._pending[0][0] <= self.clock.now() + 1e-12

    def has_data(self) -> bool:
        """Data waiting on a port that is still plugged in (nobody may be reading it yet)."""
        link = self.link
        if not link.connected or link.generation != self._generation:
            return False
        return bool(link._to_host) or (
            bool(self._pending) and self._pending[0][0] <= self.clock.now() + 1e-12
        )

    def next_due(self) -> float | None:
        """Host time (s) at which the next delayed chunk becomes readable, None if none."""
        return self._pending[0][0] if self._pending else None

    def read(self, timeout: float) -> bytes:
        self._check()
        clock = self.clock
        with clock._cond:  # take and stamp at one virtual time (the holder waits for it)
            if not clock._free():  # the holder waits for this thread from now on
                clock._threads[threading.get_ident()] = threading.current_thread()
            deadline = clock.now() + max(float(timeout), 0.0)
            while True:
                data = self._take()
                if data:
                    return data
                now = clock.now()
                left = deadline - now
                if left <= 1e-12:
                    return b""
                step = min(clock.tick_s, left)
                if self._pending:  # wake up exactly when the next delayed chunk is readable
                    step = min(step, max(self._pending[0][0] - now, 1e-9))
                if clock._free():
                    clock.advance(step)
                elif not clock._park(deadline, self.ready, self, None):
                    return b""  # a moment of real time: let the caller look at its stop flag
                self._check()

    def close(self) -> None:
        self.clock._drop_transport(self)


def open_loop_device(
    name: str,
    settings: SimSettings | None = None,
    motion: MotionSource | None = None,
    *,
    clock: VirtualClock,
    sensors: int = 0,
    motions: list[MotionSource | None] | None = None,
    handshake_timeout: float = 2.0,
    os_delay_ms: float = 0.0,
    bauds: tuple[int, ...] | None = None,
    label: str | None = None,
    device_class: Any = None,
    address: str | None = None,
    plugin_name: str = "sim-loop",
) -> XsensDevice:
    """A simulated device on an in-memory link, opened and handshaken like a real one.

    Returns an ``XsensDevice`` (``sensors`` ≥ 1: an ``XbusMasterDevice`` for a simulated bus
    master with that many sensors and ``motions``) whose receive times and deadlines are
    ``clock``'s, the host seeing each delivery ``os_delay_ms`` (exponential mean)
    late; ``.simulator`` is the ``SimulatedMTi`` / ``SimulatedMaster`` (faults, truth).
    ``bauds``: the baud rates the host tries, as over a serial port (None: the link has no
    baud rate; with rates, a host at the wrong one reads noise, as from a real port);
    ``label``: the device's name (default ``name``); ``device_class``: an ``XsensDevice``
    subclass to open, ``address`` and ``plugin_name`` what it says it is (the sim plugin's).
    ``host_clock`` of the device is ``clock``.
    Closing the device stops nothing else: the simulator has no thread.
    """
    link = LoopLink(name)
    sim: SimulatedMTi
    if sensors:
        sim = SimulatedMaster(name, settings, motions, sensors=sensors, start=False, link=link,
                              clock=clock.now)  # fmt: skip
    else:
        sim = SimulatedMTi(name, settings, motion, start=False, link=link, clock=clock.now)
    clock.attach(sim)

    seed = sim.settings.seed or 0

    def reopen() -> LoopTransport:
        return LoopTransport(link, clock, os_delay_ms=os_delay_ms, seed=seed)

    device_class: Any = device_class or (XbusMasterDevice if sensors else XsensDevice)
    dev = device_class(
        reopen(),
        name=label or name,
        address=address or link.path,
        plugin_name=plugin_name,
        bauds=bauds,
        handshake_timeout=handshake_timeout,
        reopen=reopen,
        simulator=sim,
        clock_ns=clock.now_ns,
    )
    dev.host_clock = clock
    return dev
