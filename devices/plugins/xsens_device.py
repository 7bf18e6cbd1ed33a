"""An Xsens MTi/MTx on any byte transport: the robust handshake, configuration and streaming.

Shared by the ``xsens-serial`` (pyserial) and ``xsens-usb`` (pyusb bulk endpoints) plugins; the
transport only moves bytes (``write``, ``read(timeout)``, optionally ``set_baud``).

Handshake (devices may boot straight into measurement and keep streaming, or ignore the first
GoToConfig messages): at each candidate baud rate, send GoToConfig every 50 ms while parsing
everything that arrives, answer a WakeUp with WakeUpAck, until GoToConfigAck. A baud rate at which
valid Xbus messages arrive but no ack comes gets a Reset (the device reboots, sends WakeUp, is
answered) and one more round. Then DeviceID, ProductCode, FirmwareRev are read, and after
``configure`` the Configuration message (the ``.mtb`` header). ``configure`` reads the output
configuration back from the ack and raises ``DeviceError`` when it differs from the request.

Hardware sync (``StreamConfig.sync``): "out" sends SetSyncSettings with one entry
IntervalTransitionMeasurement on the SyncOut line (a pulse every ``skip_factor + 1`` samples,
i.e. every ``sync_period_s``; the device marks each pulse's sample with the StatusWord SyncOut
bit); "in" sends TriggerIndication on the SyncIn line (the device marks the sample at which a
pulse arrives with the StatusWord SyncIn bit and stamps the pulse with its own clock in a
TriggerIn1 packet, ``Samples.trigger_time_s``). TriggerIndication rather than
ClockBiasEstimation: it leaves the device clock free-running, so the raw SampleTimeFine stays
one clean crystal and ``devices.timesync.hwsync.align_on_markers`` maps it through the pulses;
ClockBiasEstimation would steer the clock and needs a steady external clock of known period.
The ack must echo the settings; an Error reply raises one ``DeviceError`` naming the device.

While streaming a dedicated thread reads large chunks (everything waiting) and queues them with
``time.monotonic_ns()`` taken right after each read, so a slow consumer never lets the OS buffer
overflow; ``read`` hands the queued batches out with their stream offsets, and decodes the bytes
of each ``read`` call at once (``devices.xbus.Decoder``): the ``Decoded`` frames completed by
that call are attached to its last batch (``samples``; None on the others).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from devices.base import Batch, Device, Identity, StreamConfig
from devices.errors import DeviceDisconnected, DeviceError, DeviceTimeout
from devices.xbus import (
    MID,
    RATE_MAX,
    XDI,
    StreamParser,
    SyncFunction,
    SyncLine,
    SyncPolarity,
    SyncSetting,
    build_sync_settings,
    encode_message,
    parse_device_id,
    parse_error,
    parse_firmware_rev,
    parse_output_configuration,
    parse_product_code,
    parse_sync_settings,
)
from devices.xbus import build_output_configuration as _build_oc
from devices.xbus.decode import Decoder

__all__ = [
    "OUTPUT_IDS",
    "STANDARD_BAUDS",
    "Transport",
    "XsensDevice",
    "output_configuration_for",
    "sync_settings_for",
]

#: Baud rates tried, most likely first (115200 is the factory default, 921600 usual for MTi).
STANDARD_BAUDS: tuple[int, ...] = (
    115200, 921600, 2000000, 460800, 230400, 57600, 38400, 19200, 9600,
)  # fmt: skip

#: StreamConfig output names -> MTData2 data id (float32, ENU).
OUTPUT_IDS: dict[str, int] = {
    "packet_counter": XDI.PacketCounter,
    "sample_time_fine": XDI.SampleTimeFine,
    "acc": XDI.Acceleration,
    "gyr": XDI.RateOfTurn,
    "mag": XDI.MagneticField,
    "quat": XDI.Quaternion,
    "free_acc": XDI.FreeAcceleration,
    "status": XDI.StatusWord,
    "temperature": XDI.Temperature,
}
_EVERY_PACKET = {XDI.PacketCounter, XDI.SampleTimeFine}
SYNC_OUT_PULSE_WIDTH_US = 1000  #: SyncOut pulse width (µs; well within a 100 Hz sample)
_GOTOCONFIG_INTERVAL_S = 0.05
_READ_TIMEOUT_S = 0.02


class Transport(Protocol):
    """Moves bytes to and from one device."""

    name: str

    def write(self, data: bytes) -> None: ...

    def read(self, timeout: float) -> bytes:
        """Everything waiting (at least one byte unless ``timeout`` s pass; then b"")."""
        ...

    def close(self) -> None: ...


def output_configuration_for(config: StreamConfig) -> list[tuple[int, int]]:
    """[(data_id, rate), ...] asking for ``config`` (counters and time stamps in every packet)."""
    items = []
    for name in config.outputs:
        if name not in OUTPUT_IDS:
            raise DeviceError(
                f"output {name!r} is not supported by the Xsens plugins; use {sorted(OUTPUT_IDS)}"
            )
        did = OUTPUT_IDS[name]
        items.append((did, RATE_MAX if did in _EVERY_PACKET else int(config.rate_hz)))
    return items


def sync_settings_for(config: StreamConfig) -> list[SyncSetting]:
    """SetSyncSettings entries for ``config.sync`` ("" -> none; see the module docstring)."""
    if not config.sync:
        return []
    if config.sync == "in":
        return [
            SyncSetting(
                function=SyncFunction.TriggerIndication,
                line=SyncLine.SyncIn,
                polarity=SyncPolarity.RisingEdge,
                trigger_once=0,
                skip_first=0,
                skip_factor=0,
                pulse_width=0,
                delay=0,
            )
        ]
    if config.sync != "out":
        raise DeviceError(f"sync role {config.sync!r}: use 'out' or 'in'")
    every = round(config.sync_period_s * config.rate_hz)
    if not 1 <= every <= 0x10000:
        raise DeviceError(
            f"sync period {config.sync_period_s} s at {config.rate_hz} Hz: give a period of "
            f"1 to 65536 samples"
        )
    return [
        SyncSetting(
            function=SyncFunction.IntervalTransitionMeasurement,
            line=SyncLine.SyncOut,
            polarity=SyncPolarity.RisingEdge,
            trigger_once=0,
            skip_first=0,
            skip_factor=every - 1,
            pulse_width=SYNC_OUT_PULSE_WIDTH_US,
            delay=0,
        )
    ]


class XsensDevice(Device):
    """An Xsens device reached through ``transport`` (already open).

    ``bauds``: rates to try (``None`` when the transport has no baud rate, e.g. USB);
    ``handshake_timeout``: seconds per baud rate once valid messages are seen.
    """

    def __init__(
        self,
        transport: Transport,
        *,
        name: str,
        address: str,
        plugin_name: str,
        bauds: tuple[int, ...] | None = STANDARD_BAUDS,
        handshake_timeout: float = 2.0,
        reopen: Any = None,
        simulator: Any = None,
        clock_ns: Callable[[], int] | None = None,
    ):
        if simulator is not None:
            self.simulator = simulator
        self.transport = transport
        #: host monotonic clock in ns (receive times, handshake deadlines): the real one, or a
        #: ``devices.sim.loop.VirtualClock``'s for a simulator on an in-memory link
        self._now_ns: Callable[[], int] = clock_ns or time.monotonic_ns
        self.name = name
        self.address = address
        self.plugin_name = plugin_name
        self.bauds = bauds
        self.baud: int | None = None
        self.handshake_timeout = handshake_timeout
        self._reopen = reopen  # callable -> new transport (for reconnects)
        self._identity: Identity | None = None
        self._header = b""
        self.config: StreamConfig | None = None
        self.output_config: list[tuple[int, int]] = []
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._broken: BaseException | None = None
        self._offset = 0
        self._stats: dict[str, Any] = {"bytes": 0, "reads": 0, "frames": 0, "bad_bytes": 0}
        self._decoder = Decoder()
        self.handshake()

    # ------------------------------------------------------------------ handshake
    def _now_s(self) -> float:
        return self._now_ns() / 1e9

    def _send(self, mid: int, payload: bytes = b"") -> None:
        try:
            self.transport.write(encode_message(mid, payload))
        except OSError as exc:
            raise DeviceDisconnected(f"{self.name}: cannot write to the device ({exc})") from exc

    def _read_messages(self, parser: StreamParser, timeout: float) -> list:
        try:
            data = self.transport.read(timeout)
        except OSError as exc:
            raise DeviceDisconnected(f"{self.name}: cannot read from the device ({exc})") from exc
        return parser.feed(data) if data else []

    def _try_config(self, duration: float) -> str:
        """GoToConfig until acked: 'config', 'alive' (messages but no ack) or 'silent'.

        What arrived by the deadline counts: once it has passed, the bytes waiting are read
        once more (without waiting) before giving up, so a host that was busy elsewhere past the
        deadline does not take an answering device for a silent one."""
        parser = StreamParser()
        seen = False
        t_end = self._now_s() + duration
        next_send = 0.0
        while True:
            now = self._now_s()
            last_look = now >= t_end
            if not last_look and now >= next_send:
                self._send(MID.GoToConfig)
                next_send = now + _GOTOCONFIG_INTERVAL_S
            for msg in self._read_messages(parser, 0.0 if last_look else _READ_TIMEOUT_S):
                if not seen:
                    seen = True
                    t_end = max(t_end, self._now_s() + self.handshake_timeout)
                if msg.mid == MID.WakeUp:
                    self._send(MID.WakeUpAck)
                elif msg.mid == MID.GoToConfigAck:
                    return "config"
            if last_look and self._now_s() >= t_end:
                return "alive" if seen else "silent"

    def handshake(self) -> None:
        """Bring the device into configuration mode and read its identity."""
        bauds = self.bauds or (None,)
        probe = min(0.25, self.handshake_timeout)  # GoToConfig is answered within ~10 ms
        found = False
        for baud in bauds:
            if baud is not None:
                self.transport.set_baud(baud)  # type: ignore[attr-defined]
            state = self._try_config(probe)
            if state == "alive":
                self._send(MID.Reset)
                after_reset = getattr(self.transport, "after_reset", None)
                if after_reset is not None:  # USB devices re-enumerate after a Reset
                    after_reset()
                state = self._try_config(self.handshake_timeout)
                if state != "config":
                    raise DeviceTimeout(
                        f"{self.name}: the device streams at {baud or 'its'} baud but ignores "
                        "GoToConfig and Reset; power-cycle it and try again"
                    )
            if state == "config":
                self.baud = baud
                found = True
                break
        if not found:
            tried = ", ".join(str(b) for b in bauds if b) or "the USB link"
            raise DeviceTimeout(
                f"{self.name}: no answer from the device (tried {tried}); check that it is an "
                "Xsens device, powered, and not held by another program (e.g. ModemManager)"
            )
        did = parse_device_id(self.request(MID.ReqDID, expect=MID.DeviceID))
        code = parse_product_code(self.request(MID.ReqProductCode, expect=MID.ProductCode))
        fw = parse_firmware_rev(self.request(MID.ReqFWRev, expect=MID.FirmwareRev))
        identity = Identity(f"{did:08X}", code, ".".join(str(v) for v in fw[:3]))
        if self._identity is not None and identity.device_id != self._identity.device_id:
            raise DeviceError(
                f"{self.name}: another device ({identity.device_id}) answers where "
                f"{self._identity.device_id} was; plug the right device back in"
            )
        self._identity = identity
        self._header = self._configuration_message()

    def _configuration_message(self) -> bytes:
        """The device's Configuration message (the .mtb header), or b"" for a device that
        does not answer ReqConfiguration (the log then starts with its other messages)."""
        try:
            payload = self.request(MID.ReqConfiguration, expect=MID.Configuration)
        except DeviceDisconnected:
            raise
        except DeviceError:
            return b""
        return encode_message(MID.Configuration, payload)

    def request(
        self, mid: int, payload: bytes = b"", *, expect: int | None = None, timeout: float = 1.0
    ) -> bytes:
        """Send a message in configuration mode and return the payload of the answer
        (``expect``, by default MID + 1); an Error answer raises ``DeviceError``."""
        expect = mid + 1 if expect is None else expect
        parser = StreamParser()
        for _ in range(3):
            self._send(mid, payload)
            t_end = self._now_s() + timeout / 3
            last_look = False
            while not last_look:  # after the deadline, one more look at what arrived by then
                last_look = self._now_s() >= t_end
                for msg in self._read_messages(parser, 0.0 if last_look else _READ_TIMEOUT_S):
                    if msg.mid == expect:
                        return bytes(msg.payload)
                    if msg.mid == MID.Error:
                        err = parse_error(bytes(msg.payload))
                        raise DeviceError(
                            f"{self.name}: the device refused message 0x{mid:02X}: "
                            f"{err.name} ({err.description})"
                        )
        raise DeviceTimeout(f"{self.name}: no answer to message 0x{mid:02X} within {timeout} s")

    # ------------------------------------------------------------------ Device API
    @property
    def identity(self) -> Identity:
        assert self._identity is not None
        return self._identity

    @property
    def header(self) -> bytes:
        return self._header

    def configure(self, config: StreamConfig) -> StreamConfig:
        asked = output_configuration_for(config)
        got = parse_output_configuration(
            self.request(MID.SetOutputConfiguration, _build_oc(asked), timeout=1.5)
        )
        if sorted(got) != sorted(asked):
            show = ", ".join(f"0x{d:04X}@{r}" for d, r in got)
            raise DeviceError(
                f"{self.name}: the device applied a different output configuration ({show}) "
                f"than asked ({config.rate_hz} Hz); choose a rate it supports "
                "(a divisor of its maximum rate, e.g. 100, 200, 400, 1000 or 2000 Hz)"
            )
        self._configure_sync(config)
        self.config = config
        self.output_config = got
        self._header = self._configuration_message()
        return config

    def _configure_sync(self, config: StreamConfig) -> None:
        """SetSyncSettings for ``config.sync`` (nothing is sent without a sync role)."""
        asked = sync_settings_for(config)
        if not asked:
            return
        role = "SyncOut" if config.sync == "out" else "SyncIn"
        try:
            ack = self.request(MID.SetSyncSettings, build_sync_settings(asked))
            got = parse_sync_settings(ack)
        except DeviceTimeout:
            raise
        except (DeviceError, ValueError) as exc:
            raise DeviceError(
                f"{self.name}: the device refused the {role} sync settings "
                f"({str(exc).removeprefix(f'{self.name}: ')}); check that it has {role} "
                "(MTi 1/10/100/600 series) or record without --sync-out/--sync-in"
            ) from None
        if got != asked:
            raise DeviceError(
                f"{self.name}: the device applied other {role} sync settings ({got}) than "
                f"asked ({asked}); record without --sync-out/--sync-in"
            )

    def start(self) -> None:
        if self.config is None:
            raise DeviceError(f"{self.name}: configure the device before starting it")
        self._stop.clear()
        self._broken = None
        self._offset = 0
        self._decoder = Decoder()
        self._queue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._reader, name=f"read-{self.name}", daemon=True)
        self.started_wall_ns = time.time_ns()
        self.started_mono_ns = self._now_ns()
        self._thread.start()
        self._send(MID.GoToMeasurement)

    def _reader(self) -> None:
        q = self._queue
        while not self._stop.is_set():
            try:
                data = self.transport.read(0.05)
            except Exception as exc:  # any transport failure means the link is gone
                self._broken = exc
                q.put(None)
                return
            if data:
                q.put((data, self._now_ns()))

    def read(self, timeout: float = 0.0) -> list[Batch]:
        out: list[Batch] = []
        broken = False
        try:
            item = self._queue.get(timeout=timeout) if timeout > 0 else self._queue.get_nowait()
        except queue.Empty:
            item = ()
        while item != ():
            if item is None:
                broken = True
                break
            data, t_ns = item
            out.append(Batch(data=data, t_host_ns=t_ns, offset=self._offset))
            self._offset += len(data)
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                item = ()
        if out:
            self._decode(out)
        if broken and not out:
            raise DeviceDisconnected(f"{self.name}: disconnected ({self._broken})")
        if broken:
            self._queue.put(None)  # report it on the next call, after these batches
        return out

    def _decode(self, batches: list[Batch]) -> None:
        """Decode the bytes of one read() call at once (a numpy decode per call, not per read
        of the port) and attach the result to the last batch."""
        data = b"".join(b.data for b in batches) if len(batches) > 1 else batches[0].data
        dec = self._decoder.feed(data)
        frames = sum(len(s) for s in dec.devices.values())
        batches[-1].samples = dec
        self._stats["bytes"] += len(data)
        self._stats["reads"] += len(batches)
        self._stats["frames"] += frames
        self._stats["bad_bytes"] += dec.bad_bytes

    def _stop_reader(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None

    def stop(self) -> None:
        self._stop_reader()
        try:
            if self._try_config(1.0) != "config":
                raise DeviceTimeout(f"{self.name}: did not leave measurement mode")
        except DeviceDisconnected:
            pass

    def close(self) -> None:
        self._stop_reader()
        try:
            self.transport.close()
        except Exception:
            pass

    def reconnect(self, timeout: float = 2.0) -> bool:
        if self._reopen is None:
            return False
        self._stop_reader()
        try:
            self.transport.close()
        except Exception:
            pass
        try:
            self.transport = self._reopen()
            if self.baud is not None:
                self.bauds = (self.baud, *(b for b in (self.bauds or ()) if b != self.baud))
            self.handshake()
            if self.config is not None:
                self.configure(self.config)
            self.start()
        except (DeviceError, OSError):
            return False
        return True

    def stats(self) -> dict[str, Any]:
        return dict(self._stats)
