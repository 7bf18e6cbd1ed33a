"""Live IMU samples for the guided calibration, taken from the devices a recorder is recording.

The recorder (``app.recording.recorder.Recorder``) reads every device and writes the raw bytes
into the session; the guide needs the same data decoded. :class:`LiveSamples` sits between the two
without changing either: :meth:`LiveSamples.tee` wraps a device so that every batch the recorder
reads is also decoded (the plugin's own decoding, ``Batch.samples``, or else a
``devices.xbus`` ``Decoder`` per device) and queued as
``(segment, acc, gyr)``; :meth:`LiveSamples.poll` lets the recorder poll once and returns what
was queued. The raw bytes are passed on untouched.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from app.recording.clock import SYSTEM_CLOCK, Clock
from devices.base import Batch, Device, Identity, StreamConfig
from devices.xbus.decode import Decoder

__all__ = ["LiveSamples", "TeeDevice"]


class TeeDevice(Device):
    """A device whose batches are also handed to ``sink(batches)``; everything else is the
    wrapped device's (attributes are looked up on it)."""

    def __init__(self, device: Device, sink: Callable[[list[Batch]], None]) -> None:
        self._dev = device
        self._sink = sink

    def __getattr__(self, name: str) -> Any:
        return getattr(self._dev, name)

    # Device declares these as class attributes, which would hide the wrapped device's values
    name = property(lambda self: self._dev.name)  # type: ignore[assignment]
    address = property(lambda self: self._dev.address)  # type: ignore[assignment]
    plugin_name = property(lambda self: self._dev.plugin_name)  # type: ignore[assignment]
    started_wall_ns = property(lambda self: self._dev.started_wall_ns)  # type: ignore[assignment]
    started_mono_ns = property(lambda self: self._dev.started_mono_ns)  # type: ignore[assignment]

    @property
    def identity(self) -> Identity:
        return self._dev.identity

    @property
    def header(self) -> bytes:
        return self._dev.header

    def configure(self, config: StreamConfig) -> StreamConfig:
        return self._dev.configure(config)

    def start(self) -> None:
        self._dev.start()

    def read(self, timeout: float = 0.0) -> list[Batch]:
        batches = self._dev.read(timeout)
        if batches:
            self._sink(batches)
        return batches

    def stop(self) -> None:
        self._dev.stop()

    def close(self) -> None:
        self._dev.close()

    def reconnect(self, timeout: float = 2.0) -> bool:
        return self._dev.reconnect(timeout)

    def stats(self) -> dict[str, Any]:
        return self._dev.stats()


class LiveSamples:
    """Decoded acc (m/s²) and gyr (rad/s) per segment from the batches of tee'd devices.

    ``poller``: called by :meth:`poll` to make the devices be read (e.g. ``recorder.poll``);
    ``clock``: whose time :meth:`poll` waits (the recorder's, ``app.recording.clock``).
    """

    def __init__(
        self, poller: Callable[[], None] | None = None, *, clock: Clock = SYSTEM_CLOCK
    ) -> None:
        self.poller = poller
        self.clock = clock
        self._queue: list[tuple[str, np.ndarray, np.ndarray]] = []
        self._decoders: dict[str, Decoder] = {}
        self._lock = threading.Lock()
        self.samples: dict[str, int] = {}

    def tee(self, segment: str, device: Device) -> TeeDevice:
        """Wrap ``device`` of ``segment`` so that its batches are decoded here too."""
        self._decoders[segment] = Decoder()
        self.samples[segment] = 0
        return TeeDevice(device, lambda batches: self._take(segment, batches))

    def _take(self, segment: str, batches: list[Batch]) -> None:
        # a plugin that decodes attaches the samples of a read call to its last batch; use
        # those, and decode here only for plugins that do not: all bytes of the call at once,
        # as decoding costs about the same for one batch as for a hundred
        given = [b.samples for b in batches if b.samples is not None]
        if given:
            results = given
        else:
            data = b"".join(b.data for b in batches) if len(batches) > 1 else batches[0].data
            results = [self._decoders[segment].feed(data)]
        for res in results:
            for smp in res.devices.values():
                acc = smp.fields.get("acc")
                gyr = smp.fields.get("gyr")
                if acc is None or gyr is None or not len(acc):
                    continue
                ok = np.all(np.isfinite(acc), axis=1) & np.all(np.isfinite(gyr), axis=1)
                if ok.any():
                    with self._lock:
                        self._queue.append((segment, acc[ok], gyr[ok]))
                        self.samples[segment] += int(ok.sum())

    def poll(self, timeout: float = 0.0) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Poll the devices once (through ``poller``) and return the decoded batches; when
        nothing came, wait up to ``timeout`` s first."""
        if self.poller is not None:
            self.poller()
        with self._lock:
            out, self._queue = self._queue, []
        if not out and timeout > 0:
            self.clock.wait(timeout)
        return out
