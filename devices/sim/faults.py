"""Fault and behaviour settings of a simulated MTi, and the ground-truth log it keeps.

``SimSettings`` fixes how the device behaves from boot (identity, clock, delivery, handshake
quirks); faults that happen *during* a run are requested on the running device
(``SimulatedMTi.corrupt``, ``drop_frames``, ``stall``, ``disconnect``, ``reconnect``) or scheduled
up front with ``SimSettings.schedule`` as ``(t_s_after_start_of_measurement, action, arg)``
(action ``corrupt``, ``drop``, ``stall``, ``disconnect`` or ``reboot``: unplugged for ``arg`` s,
then it boots again with its clock and counter restarted).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["BOOT_MODES", "SimSettings", "TruthLog"]

BOOT_MODES = ("wakeup", "config", "measurement")


@dataclass
class SimSettings:
    """How a simulated MTi behaves.

    Identity: ``device_id`` (32-bit), ``product_code``, ``firmware`` (major, minor, revision).
    Clock: ``offset_s`` (device clock at boot, s) and ``drift_ppm``; ``time_scale`` > 1 runs the
    device clock, and so its samples and motion, that many times faster than real time (the
    recorder must then scale host times alike, see ``DeviceClock``); ``stf_wrap`` is where
    SampleTimeFine wraps (2**32, or 864_000_000 = one day on MTi 10/100); ``counter_start`` is the
    first PacketCounter.
    Rates: output rates must divide ``base_rate_hz``; others are rounded to the nearest divisor,
    and the ack says so (which the plugin must refuse). Every frame holds every configured output
    (sent at the highest configured rate).
    Serial: ``baud`` the device talks at; a host at another baud sees garbage.
    Boot: ``boot_mode`` "wakeup" (sends WakeUp, waits 0.5 s for WakeUpAck, then measures, as a
    real MTi does), "config" (waits in configuration mode) or "measurement" (streams at once with
    ``boot_rate_hz``); ``ignore_gotoconfig`` ignores that many GoToConfig messages after
    power-on (not after a Reset); ``never_answer`` makes it ignore everything and send nothing.
    Delivery: ``burst_ms`` > 0 holds bytes and releases them every ``burst_ms`` like an FTDI
    converter's latency timer (16 ms), each interval ``burst_jitter_ms`` longer at most
    (uniform; a real converter's timer is not locked to the host's, default 0: exactly
    periodic); ``spike_prob`` is the chance per release of an extra delay of up to
    ``spike_max_ms``. ``buffer_limit`` bytes may wait for a slow host before data are
    dropped (counted in ``stats['overflow_bytes']``).
    Hardware sync: ``sync_out_period_s`` > 0 emits a SyncOut pulse on the first sample of every
    such period of device time (StatusWord bit 22, SyncOut marker, on that sample); ``sync_in``
    is a callable ``(t0, t1) -> host times`` (s, ``time.monotonic()``) of the pulses on the
    SyncIn line in (t0, t1] (e.g. another simulator's ``sync_out_pulses``): the first sample
    after each pulse gets StatusWord bit 21 (SyncIn marker). Once the host sends
    SetSyncSettings, those settings rule instead (as on a device): SyncOut pulses every
    ``skip_factor + 1`` samples with IntervalTransitionMeasurement on the SyncOut line, SyncIn
    markers, and TriggerIn1 packets stamping each pulse (``devices.sim.trigger``), only with
    TriggerIndication (``sync_in`` is then just the wire).
    ``sync_lines`` False: a device without sync connector (SetSyncSettings gets an Error).
    """

    device_id: int = 0x03700001
    product_code: str = "MTi-630-8A1G6"
    firmware: tuple[int, int, int] = (1, 8, 2)
    base_rate_hz: int = 2000
    offset_s: float = 0.0
    drift_ppm: float = 0.0
    time_scale: float = 1.0
    stf_wrap: int = 1 << 32
    counter_start: int = 0
    baud: int = 921600
    boot_mode: str = "wakeup"
    boot_rate_hz: int = 100
    ignore_gotoconfig: int = 0
    never_answer: bool = False
    burst_ms: float = 0.0
    burst_jitter_ms: float = 0.0
    spike_prob: float = 0.0
    spike_max_ms: float = 50.0
    buffer_limit: int = 4 << 20
    seed: int = 0
    sync_out_period_s: float = 0.0
    sync_in: Any = None
    sync_lines: bool = True
    schedule: list[tuple[float, str, object]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.boot_mode not in BOOT_MODES:
            raise ValueError(f"boot_mode {self.boot_mode!r}: use one of {', '.join(BOOT_MODES)}")
        if not 0 < self.time_scale <= 100:
            raise ValueError(f"time_scale {self.time_scale} outside (0, 100]")
        if not 1 <= self.boot_rate_hz <= self.base_rate_hz:
            raise ValueError(f"boot_rate_hz {self.boot_rate_hz} outside 1..{self.base_rate_hz}")


class TruthLog:
    """What the simulated device really did, for tests (grows in chunks, no per-sample objects).

    Per sample taken: ``counter`` (unwrapped PacketCounter, int64), ``t_host_ns`` (host
    ``time.monotonic_ns()`` at which the sample was taken), ``device_s`` (device clock, s),
    ``sent`` (False when dropped by a fault or lost while unplugged), ``acc``/``gyr`` as
    generated (float64, before the float32 rounding of the wire).
    """

    def __init__(self) -> None:
        self._chunks: list[dict[str, np.ndarray]] = []

    def add(self, **arrays: np.ndarray) -> None:
        self._chunks.append(arrays)

    def arrays(self) -> dict[str, np.ndarray]:
        """All samples so far, concatenated per field."""
        chunks = list(self._chunks)
        if not chunks:
            return {
                "counter": np.zeros(0, np.int64),
                "t_host_ns": np.zeros(0, np.int64),
                "device_s": np.zeros(0),
                "sent": np.zeros(0, bool),
                "acc": np.zeros((0, 3)),
                "gyr": np.zeros((0, 3)),
            }
        return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
