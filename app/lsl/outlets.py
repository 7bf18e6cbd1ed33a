"""``armtrack record --lsl``: LSL outlets fed beside the recording, never in its way.

Per segment one stream (each sensor behind a bus master too): type ``IMU``, name
``armtrack <segment>``, source id ``armtrack/<subject>/<segment>/<device id>`` (the sensor's
id; stable across runs, so LabRecorder and inlets find it again after a restart), 9 float32
channels acc x/y/z (m/s²), gyr x/y/z (rad/s), mag x/y/z (a.u.) with labels, units and types in
``desc()/channels``, nominal rate = the device's. A marker stream ``armtrack markers`` (one
string channel, irregular rate) carries trial and calibration-step starts and ends
(``LslGuideMarkers``) and device events; with the live view, ``armtrack angles`` (5 float32
channels: adduction, flexion, carrying, pronation, elevation in degrees, from the constrained
live estimate) follows it.

Time stamps: every sample is stamped on the LSL clock (``pylsl.local_clock()``) through the
session's clock model: the device times (SampleTimeFine, HID timestamp, else counter / rate)
and receive times of each device go through a causal clock model
(``devices.timesync.CausalClock``, as the live view), which gives each sample's host time (one
model per device read: a master's sensors share its clock, so a frame gets one stamp);
that is converted to the LSL clock with the offset between ``local_clock()`` and
``time.monotonic()`` measured at start. Not the time the chunk arrived.

Never blocking: the recorder's hot path only appends each read's decoded samples to a bounded
deque (``feed``, through ``tee``); a worker thread stamps and pushes. liblsl itself never blocks
a push (a consumer that stalls only fills its own buffer, bounded by ``max_buffered`` seconds).
When ``max_pending`` reads are waiting (the worker is starved), further reads are left out of
LSL (counted in ``dropped_reads``) — the raw log gets every byte regardless. An outlet whose push
fails is recreated (``restart``) and the error counted; the recording goes on.
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from app.lsl import lsl_minus_monotonic, require_pylsl
from app.recording.tap import TeeDevice
from devices.base import Batch, Device
from devices.timesync import CausalClock, receive_times
from devices.xbus import MID

__all__ = [
    "ANGLE_CHANNELS",
    "IMU_CHANNELS",
    "LslGuideMarkers",
    "LslPublisher",
    "imu_source_id",
]

IMU_CHANNELS: tuple[tuple[str, str, str], ...] = tuple(
    (f"{q}_{a}", unit, kind)
    for q, unit, kind in (
        ("acc", "m/s^2", "Acceleration"),
        ("gyr", "rad/s", "AngularVelocity"),
        ("mag", "a.u.", "MagneticField"),
    )
    for a in "xyz"
)
ANGLE_CHANNELS = ("adduction", "flexion", "carrying", "pronation", "elevation")
WORK_EVERY_S = 0.01
LINGER_S = 0.5  # at the end, for inlets to receive the last chunks before the outlets go


def imu_source_id(subject: str, segment: str, device_id: str) -> str:
    """The stable source id of a device's IMU stream."""
    return f"armtrack/{subject}/{segment}/{device_id}"


def _channels(info: Any, names: list[tuple[str, str, str]]) -> None:
    chans = info.desc().append_child("channels")
    for label, unit, kind in names:
        ch = chans.append_child("channel")
        ch.append_child_value("label", label)
        ch.append_child_value("unit", unit)
        ch.append_child_value("type", kind)


class _Stream:
    """One segment's outlet."""

    def __init__(self, segment: str, device_id: str, rate_hz: float, source_id: str) -> None:
        self.segment, self.device_id, self.rate_hz = segment, device_id, float(rate_hz)
        self.source_id = source_id
        self.outlet: Any = None
        self.pushed = 0


class _Source:
    """One device the recorder reads (a sensor, or a bus master with its sensors) and its
    clock model: ``buses`` maps the bus id of each sensor behind a master to its segment
    (None: a device of its own, whose one decoded bus id is its segment's)."""

    def __init__(self, segments: dict[int | None, str], rate_hz: float) -> None:
        self.buses = segments
        self.rate_hz = float(rate_hz)
        self.clock = CausalClock()  # a master's sensors share its clock: one model for all


class LslPublisher:
    """The LSL outlets of one recording (see the module docstring).

    ``devices``: segment -> (device id, rate Hz), one IMU stream each; ``masters``: the devices
    that are bus masters, by the name the recorder reads them under (``master-N``) -> their
    segments -> bus id (those segments' device ids are their sensors'); ``t0_mono_ns``,
    ``time_scale``: the session
    clock (session s = (monotonic ns − t0) / 1e9 × time_scale); ``angles``: also publish
    ``armtrack angles``; ``warn``: one line for a failure (the recording goes on).
    """

    def __init__(
        self,
        *,
        subject: str,
        devices: dict[str, tuple[str, float]],
        t0_mono_ns: int,
        masters: dict[str, dict[str, int]] | None = None,
        time_scale: float = 1.0,
        angles: bool = False,
        max_pending: int = 2000,
        max_buffered_s: int = 360,
        warn: Callable[[str], None] = print,
    ) -> None:
        self.lsl = require_pylsl()
        self.subject = subject
        self.t0_mono_s = t0_mono_ns / 1e9
        self.time_scale = float(time_scale)
        self.want_angles = angles
        self.max_pending = int(max_pending)
        self.max_buffered_s = int(max_buffered_s)
        self.warn = warn
        self.streams = {
            seg: _Stream(seg, dev_id, rate, imu_source_id(subject, seg, dev_id))
            for seg, (dev_id, rate) in devices.items()
        }
        behind = {seg for segs in (masters or {}).values() for seg in segs}
        self.sources = {
            seg: _Source({None: seg}, rate)
            for seg, (_id, rate) in devices.items()
            if seg not in behind
        }
        for key, segs in (masters or {}).items():
            rate = max(devices[seg][1] for seg in segs)
            self.sources[key] = _Source({bus: seg for seg, bus in segs.items()}, rate)
        self.markers: Any = None
        self.angles: Any = None
        self._marker_id = f"armtrack/{subject}/markers"
        self._angles_id = f"armtrack/{subject}/angles"
        self._queue: collections.deque = collections.deque()
        self._pending = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.dropped_reads = 0
        self.push_errors = 0
        self.restarts = 0
        self.markers_sent: list[str] = []
        self.angles_sent = 0
        self.lsl_offset_s = 0.0

    # ------------------------------------------------------------ outlets
    def _open_outlets(self) -> None:
        lsl = self.lsl
        for st in self.streams.values():
            info = lsl.StreamInfo(
                f"armtrack {st.segment}", "IMU", 9, st.rate_hz, lsl.cf_float32, st.source_id
            )
            _channels(info, list(IMU_CHANNELS))
            acq = info.desc().append_child("acquisition")
            acq.append_child_value("manufacturer", "armtrack")
            acq.append_child_value("device_id", st.device_id)
            acq.append_child_value("segment", st.segment)
            acq.append_child_value("subject", self.subject)
            st.outlet = lsl.StreamOutlet(info, 0, self.max_buffered_s)
        info = lsl.StreamInfo(
            "armtrack markers",
            "Markers",
            1,
            lsl.IRREGULAR_RATE,
            lsl.cf_string,
            self._marker_id,
        )
        self.markers = lsl.StreamOutlet(info, 0, self.max_buffered_s)
        if self.want_angles:
            info = lsl.StreamInfo(
                "armtrack angles",
                "Angles",
                len(ANGLE_CHANNELS),
                lsl.IRREGULAR_RATE,
                lsl.cf_float32,
                self._angles_id,
            )
            _channels(info, [(a, "deg", "Angle") for a in ANGLE_CHANNELS])
            self.angles = lsl.StreamOutlet(info, 0, self.max_buffered_s)

    def _close_outlets(self) -> None:
        for st in self.streams.values():
            st.outlet = None  # pylsl destroys the outlet when its object goes
        self.markers = self.angles = None

    def restart(self) -> None:
        """Close every outlet and open it again (same names and source ids): inlets recover."""
        with self._lock:
            self._close_outlets()
            self._open_outlets()
            self.restarts += 1

    # ------------------------------------------------------------ clocks
    def lsl_time(self, session_s: np.ndarray | float) -> np.ndarray:
        """Session seconds -> LSL clock seconds."""
        return np.asarray(session_s) / self.time_scale + self.t0_mono_s + self.lsl_offset_s

    def session_s(self, mono_s: float | None = None) -> float:
        return ((time.monotonic() if mono_s is None else mono_s) - self.t0_mono_s) * self.time_scale

    # ------------------------------------------------------------ recorder side (hot path)
    def tee(self, key: str, device: Device) -> TeeDevice:
        """``device`` (read under ``key``: its segment, or ``master-N``) wrapped so that each
        read is also handed to LSL (bytes untouched)."""
        return TeeDevice(device, lambda batches: self.feed(key, batches))

    def feed(self, key: str, batches: list[Batch]) -> None:
        """One read's batches of the device read under ``key``: queued, or left out of LSL
        when ``max_pending`` reads wait. Never raises, never waits."""
        try:
            dec = batches[-1].samples if batches else None
            if dec is None or key not in self.sources:
                return
            if self._pending >= self.max_pending:
                self.dropped_reads += 1
                return
            ends = [b.offset + len(b.data) for b in batches]
            times = [b.t_host_ns for b in batches]
            self._queue.append(("data", key, dec, ends, times))
            self._pending += 1
        except Exception:  # LSL must never disturb the recording
            self.dropped_reads += 1

    def marker(self, text: str, session_s: float | None = None) -> None:
        """A marker at ``session_s`` (now by default)."""
        t = self.session_s() if session_s is None else float(session_s)
        self._queue.append(("marker", text, t))

    def estimates(self, time_s: np.ndarray, constrained: Any, free: Any = None) -> None:
        """A block of the live view's estimates (``app.processing.results.Estimate``): the
        constrained one goes out as ``armtrack angles`` (degrees)."""
        if not self.want_angles:
            return
        a = constrained.angles
        up = np.asarray(constrained.quats["upper_arm"], dtype=float)
        vals = np.column_stack(
            [a.adduction, a.flexion, a.carrying, a.pronation, _elevation_deg(up)]
        ).astype(np.float32)
        ok = np.isfinite(vals).all(axis=1)
        if ok.any():
            self._queue.append(("angles", np.asarray(time_s, float)[ok], vals[ok]))

    # ------------------------------------------------------------ life cycle
    def start(self) -> None:
        self.lsl_offset_s = lsl_minus_monotonic(self.lsl.local_clock)
        self._open_outlets()
        self._thread = threading.Thread(target=self._run, name="lsl-outlets", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 5.0, linger_s: float = LINGER_S) -> None:
        """Push what is queued, give connected inlets (LabRecorder) ``linger_s`` to take in
        the last chunks (an outlet that goes away drops what it has not sent yet), then close
        the outlets. Called after the recording has ended: it waits for nothing of it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        with self._lock:
            outlets = [st.outlet for st in self.streams.values()] + [self.markers, self.angles]
            with contextlib.suppress(Exception):
                if any(o is not None and o.have_consumers() for o in outlets):
                    time.sleep(linger_s)
            self._close_outlets()

    def description(self) -> dict[str, Any]:
        """What is published, for session.json (``"lsl_outlets"``): every stream's name, type
        and source id, and ``lsl_minus_monotonic_s`` (LSL time = session s / time_scale +
        t0_mono_ns / 1e9 + lsl_minus_monotonic_s)."""
        streams = [
            {"name": f"armtrack {st.segment}", "type": "IMU", "source_id": st.source_id}
            for st in self.streams.values()
        ]
        streams.append(
            {"name": "armtrack markers", "type": "Markers", "source_id": self._marker_id}
        )
        if self.want_angles:
            streams.append(
                {"name": "armtrack angles", "type": "Angles", "source_id": self._angles_id}
            )
        return {"lsl_minus_monotonic_s": self.lsl_offset_s, "streams": streams}

    def summary(self) -> str:
        pushed = ", ".join(f"{s.segment} {s.pushed}" for s in self.streams.values())
        extra = f"; {self.dropped_reads} reads left out" if self.dropped_reads else ""
        err = ""
        if self.push_errors:
            err = f"; {self.push_errors} push errors, {self.restarts} restarts"
        angles = f"; angles {self.angles_sent}" if self.want_angles else ""
        sent = f"{pushed}; markers {len(self.markers_sent)}{angles}"
        return f"lsl: samples sent: {sent}{extra}{err}"

    # ------------------------------------------------------------ worker
    def _run(self) -> None:
        while True:
            stopping = self._stop.is_set()
            self._work()
            if stopping:
                return
            self._stop.wait(WORK_EVERY_S)

    def _work(self) -> None:
        while self._queue:
            item = self._queue.popleft()
            try:
                with self._lock:
                    self._push(item)
            except Exception as exc:  # a broken outlet: count, reopen, go on
                self.push_errors += 1
                if self.push_errors == 1:
                    self.warn(f"armtrack: warning: lsl: push failed ({exc}); reopening outlets")
                try:
                    self.restart()
                except Exception:
                    pass
            finally:
                if item[0] == "data":
                    self._pending -= 1

    def _push(self, item: tuple) -> None:
        kind = item[0]
        if kind == "marker":
            _, text, t = item
            if self.markers is not None:
                self.markers.push_sample([text], float(self.lsl_time(t)))
                self.markers_sent.append(text)
            return
        if kind == "angles":
            _, t, vals = item
            if self.angles is not None:
                self.angles.push_chunk(vals, self.lsl_time(t).tolist())
                self.angles_sent += len(vals)
            return
        _, key, dec, ends, times = item
        src = self.sources[key]
        if not dec.devices:
            return
        if None in src.buses:  # a device of its own: its (one) bus id
            rows = {src.buses[None]: dec.devices[min(dec.devices)]}
        else:
            rows = {seg: dec.devices[b] for b, seg in src.buses.items() if b in dec.devices}
        for seg, (t_session, values) in _stamped(
            src, rows, ends, times, self.t0_mono_s, self.time_scale
        ).items():
            st = self.streams[seg]
            if st.outlet is None:
                continue
            st.outlet.push_chunk(values, self.lsl_time(t_session).tolist())
            st.pushed += len(values)


def _stamped(
    src: _Source, rows: dict[str, Any], ends: list[int], times: list[int], t0_s: float, scale: float
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """segment -> (session s from the clock model, (N, 9) float32) of one read's inertial
    samples. The frames of one read (those of the first segment: behind a master every frame
    holds every sensor, at one byte offset) go through the device's clock model once, with
    their device time (SampleTimeFine, else counter / rate: a master's shared sample counter)
    and receive time; each segment then takes the times of its frames that hold acc and gyr."""
    ref = next(iter(rows.values()), None)
    if ref is None or not len(ref):
        return {}
    mid = np.asarray(ref.mid)
    data = (mid == MID.MTData2) | (mid == MID.MTData)
    off = np.asarray(ref.offset, dtype=np.int64)
    dev_t = np.asarray(ref.time_s, dtype=float)
    if not np.isfinite(dev_t[data]).all():
        dev_t = np.asarray(ref.packet_counter, dtype=float) / src.rate_hz
    data &= np.isfinite(dev_t)
    if not data.any():
        return {}
    frame_end = np.append(off[1:], ends[-1])
    recv = receive_times(frame_end, np.asarray(ends, np.int64), np.asarray(times, float) / 1e9)
    recv = np.where(np.isfinite(recv), recv, times[-1] / 1e9)
    t_frame = src.clock.update(dev_t[data], (recv[data] - t0_s) * scale)
    off_frame = off[data]
    out = {}
    for seg, smp in rows.items():
        acc, gyr = np.asarray(smp.acc, float), np.asarray(smp.gyr, float)
        i = np.searchsorted(off_frame, np.asarray(smp.offset, dtype=np.int64))
        i = np.minimum(i, off_frame.size - 1)
        ok = (off_frame[i] == smp.offset) & np.isfinite(acc).all(1) & np.isfinite(gyr).all(1)
        if ok.any():
            values = np.column_stack([acc[ok], gyr[ok], np.asarray(smp.mag, float)[ok]])
            out[seg] = (t_frame[i[ok]], values.astype(np.float32))
    return out


def _elevation_deg(upper_quat_wxyz: np.ndarray) -> np.ndarray:
    """Angle (deg) of the upper arm's long axis (segment y, proximal) from hanging down
    (segment y = global z up): 0 hanging, 90 horizontal."""
    y_global = Rotation.from_quat(upper_quat_wxyz, scalar_first=True).apply([0.0, 1.0, 0.0])
    return np.degrees(np.arccos(np.clip(y_global[:, 2], -1.0, 1.0)))


class LslGuideMarkers:
    """Guide listener: the guided calibration as markers, on the guide's clock (session s).

    What the guide says when it says it: ``calibration STEP go`` (the movement starts),
    ``complete``, ``accepted``, ``skipped``, ``redo``, ``withdrawn`` (STEP: the earlier
    accepted step that no longer counts), and ``calibration finished`` / ``quit``, each stamped
    at the guide time ``now`` of the event. And for every accepted step the step as the session
    stores it (its calibration trial in session.json): ``calibration STEP start`` at the
    step's ``start_s`` (the still phase before "go") and ``calibration STEP end`` at its
    ``end_s``. Those two are pushed when the step is accepted, so their stamps lie a few
    seconds before their arrival (LSL carries the stamp; an XDF import sorts by it)."""

    KINDS = ("go", "complete", "accepted", "skipped", "redo", "withdrawn", "finished", "quit")

    def __init__(self, publisher: LslPublisher) -> None:
        self.publisher = publisher

    def on_events(self, events: list[Any], guide: Any, now: float) -> None:
        for ev in events:
            if ev.kind not in self.KINDS:
                continue
            step = ev.data.get("withdrawn") if ev.kind == "withdrawn" else ev.step
            name = f" {step}" if step else ""
            self.publisher.marker(f"calibration{name} {ev.kind}", now)
            if ev.kind == "accepted":
                out = next((o for o in guide.outcomes if o.step.key == ev.step), None)
                if out is not None and out.start_time is not None and out.end_time is not None:
                    # rounded as the session stores them (app.calibration.session.SessionMarker)
                    self.publisher.marker(f"calibration {ev.step} start", round(out.start_time, 6))
                    self.publisher.marker(f"calibration {ev.step} end", round(out.end_time, 6))
