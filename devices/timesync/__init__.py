"""Time synchronisation: put every device of a session on one host clock.

Small modules: ``counters`` (the SampleTimeFine wrap; the unwrapping and the analysis of gaps,
duplicates and reordering are ``devices.counters``), ``devicetime``,
``receive`` (receive times from the read log), ``envelope`` and ``clockmodel`` (lower-envelope
clock models, causal and whole-recording), ``live`` (the causal model fed from a live stream),
``device`` (one device end to end), ``hwsync``
(SyncIn/SyncOut markers, shared frame counters), ``resample`` (uniform grid, rotation
preserving), ``report`` (the per-device sync report), ``synth`` (synthetic streams with truth).
"""

from devices.counters import (
    COUNTER_WRAP_16,
    SAMPLE_TIME_FINE_HZ,
    STF_WRAP_32,
    STF_WRAP_DAY,
    CounterAnalysis,
    analyse_counter,
    unwrap,
)
from devices.timesync.clockmodel import (
    CausalClock,
    ClockModel,
    ClockSegment,
    causal_host_times,
    find_segments,
    fit_clock,
)
from devices.timesync.counters import detect_stf_wrap, stf_wrap_for_product
from devices.timesync.device import DeviceSync, sync_device
from devices.timesync.devicetime import device_time_s, estimate_rate_hz
from devices.timesync.envelope import Line, fit_lower_envelope, lower_hull
from devices.timesync.live import LiveDeviceClock
from devices.timesync.receive import receive_times
from devices.timesync.report import SyncReport

__all__ = [
    "COUNTER_WRAP_16",
    "SAMPLE_TIME_FINE_HZ",
    "STF_WRAP_32",
    "STF_WRAP_DAY",
    "CausalClock",
    "ClockModel",
    "ClockSegment",
    "CounterAnalysis",
    "DeviceSync",
    "Line",
    "LiveDeviceClock",
    "SyncReport",
    "analyse_counter",
    "causal_host_times",
    "detect_stf_wrap",
    "device_time_s",
    "estimate_rate_hz",
    "find_segments",
    "fit_clock",
    "fit_lower_envelope",
    "lower_hull",
    "receive_times",
    "stf_wrap_for_product",
    "sync_device",
    "unwrap",
]
