"""The clock of a recording: host monotonic time, wall time and waiting, in one object.

The recorder (``app.recording.recorder``), the session writer
(``app.recording.session_writer``) and the live-sample tap (``app.recording.tap``) read time
only through a ``Clock``. For users it is :data:`SYSTEM_CLOCK` (``time.monotonic_ns``,
``time.time_ns``, ``threading.Event.wait``), the default everywhere. Tests pass the device
simulator's virtual clock (``devices.sim.loop.VirtualClock``, which has the same methods; the
commands take it from the devices, :func:`recording_clock`) so that a recording of simulated
devices on in-memory links runs in virtual time: faster than real time and the same on a
loaded machine as on an idle one.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from typing import Any, Protocol

__all__ = ["SYSTEM_CLOCK", "Clock", "SystemClock", "recording_clock"]


class Clock(Protocol):
    def monotonic_ns(self) -> int:
        """Host monotonic time, ns (receive times, the session's ``t0_mono_ns``)."""
        ...

    def time_ns(self) -> int:
        """Wall clock, ns since the epoch (``started_utc``, ``ended_utc``)."""
        ...

    def wait(self, seconds: float, event: threading.Event | None = None) -> bool:
        """Let ``seconds`` pass, or less when ``event`` is set; True when it is set."""
        ...

    def hold(self) -> None:
        """The calling thread runs the recording from now on (a virtual clock then moves only
        when it waits, and waits for the devices' threads; the machine's clock: nothing)."""
        ...


class SystemClock:
    """The machine's clocks (what a recording of real devices runs on)."""

    monotonic_ns = staticmethod(time.monotonic_ns)
    time_ns = staticmethod(time.time_ns)

    def wait(self, seconds: float, event: threading.Event | None = None) -> bool:
        if event is None:
            time.sleep(max(seconds, 0.0))
            return False
        return event.wait(seconds)

    def hold(self) -> None:
        pass


def recording_clock(devices: Iterable[Any]) -> Clock:
    """The clock to record ``devices`` on: their ``host_clock`` (``devices.base.Device``: a
    simulator on a virtual clock), the machine's when they have none. ValueError when they
    are on different clocks (their receive times could not be compared)."""
    clocks = {id(c): c for c in (getattr(d, "host_clock", None) for d in devices)}
    if len(clocks) > 1:
        raise ValueError("the devices run on different clocks; open them on one")
    clock = next(iter(clocks.values()), None)
    return SYSTEM_CLOCK if clock is None else clock


#: the default clock of every recording
SYSTEM_CLOCK: Clock = SystemClock()
