"""The one device-plugin interface of armtrack, and plugin loading.

A *plugin* knows one kind of hardware: it discovers attached devices and opens one by address.
An opened *device* follows one life cycle::

    dev = plugin.open(address)      # connect + handshake (device left in configuration mode)
    dev.identity                    # device id, product code, firmware
    dev.configure(StreamConfig(rate_hz=100))   # read back; refuses a configuration it did not get
    dev.start()                     # measurement mode; a reader thread collects the bytes
    for batch in dev.read(timeout=0.1): ...    # raw bytes + host receive time (+ decoded samples)
    dev.stop(); dev.close()

Times: every batch carries ``t_host_ns``, the host's ``time.monotonic_ns()`` right after the read
that returned the bytes, and the stream byte offset of its first byte. ``started_wall_ns`` /
``started_mono_ns`` pair the wall clock (``time.time_ns()``) with the monotonic clock at ``start``.

Plugins register through the entry-point group ``armtrack.devices`` (``name = module:Class``);
the built-in ones register the same way (see pyproject.toml), so outside packages can add hardware.
"""

from __future__ import annotations

import abc
import contextlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from devices.errors import DeviceError

__all__ = [
    "BUILTIN_PLUGINS",
    "DEFAULT_OUTPUTS",
    "ENTRY_POINT_GROUP",
    "Batch",
    "Device",
    "DeviceInfo",
    "DevicePlugin",
    "Identity",
    "StreamConfig",
    "close_quietly",
    "load_plugins",
    "open_device",
]

ENTRY_POINT_GROUP = "armtrack.devices"
#: The plugins shipped with armtrack (also registered in pyproject.toml).
BUILTIN_PLUGINS: dict[str, str] = {
    "xsens-serial": "devices.plugins.xsens_serial:XsensSerialPlugin",
    "xsens-usb": "devices.plugins.xsens_usb:XsensUsbPlugin",
    "sim": "devices.plugins.sim:SimPlugin",
    "hid-sensor": "devices.plugins.hid_sensor:HidSensorPlugin",
    "replay": "devices.plugins.replay:ReplayPlugin",
}

#: Output names understood by every plugin (the Xsens plugins map them to MTData2 data ids).
DEFAULT_OUTPUTS: tuple[str, ...] = (
    "packet_counter",
    "sample_time_fine",
    "acc",
    "gyr",
    "mag",
    "status",
)


@dataclass(frozen=True)
class DeviceInfo:
    """One attached device found by a plugin's ``discover`` (nothing is opened)."""

    plugin: str
    address: str  #: what to pass to ``open`` (a port path, ``usb:BUS:ADDR``, ``sim:NAME``)
    description: str = ""
    vendor_id: int | None = None
    product_id: int | None = None
    serial_number: str | None = None
    kind: str = "serial"  #: serial, usb, hid, sim


@dataclass(frozen=True)
class Identity:
    """What a device says it is."""

    device_id: str  #: 8 uppercase hex digits, as printed on the case
    product_code: str
    firmware: str  #: "major.minor.revision"

    def as_dict(self) -> dict[str, str]:
        return {
            "device_id": self.device_id,
            "product_code": self.product_code,
            "firmware": self.firmware,
        }


@dataclass(frozen=True)
class StreamConfig:
    """What to stream: one sample rate (Hz) for every output in ``outputs``.

    ``sync``: hardware synchronisation role of the device when the user wired the SyncOut of
    one device to the SyncIn of another: "" (none), "out" (emit a pulse every
    ``sync_period_s`` seconds of device time, marked in its StatusWord) or "in" (mark the sample
    at which a pulse arrives on its SyncIn line). How a plugin configures it is its own
    business (Xsens: SetSyncSettings, see ``devices.plugins.xsens_device``).
    """

    rate_hz: int = 100
    outputs: tuple[str, ...] = DEFAULT_OUTPUTS
    sync: str = ""
    sync_period_s: float = 0.5

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"rate_hz": self.rate_hz, "outputs": list(self.outputs)}
        if self.sync:
            out.update(sync=self.sync, sync_period_s=self.sync_period_s)
        return out


@dataclass
class Batch:
    """The bytes of one read, exactly as received, and when they arrived.

    ``offset`` is the position of ``data[0]`` in the device's byte stream since ``start``;
    ``samples``: decoding costs about the same for one read as for a hundred, so plugins decode
    the bytes of one ``Device.read`` call at once and attach the result (a
    ``devices.xbus.decode.Decoded``: per bus id numpy arrays of the frames completed by that
    call) to the *last* batch of the call; it is None on the other batches and for plugins that
    do not decode.
    """

    data: bytes
    t_host_ns: int
    offset: int
    samples: Any = None
    info: dict[str, Any] = field(default_factory=dict)


class Device(abc.ABC):
    """An opened device. Methods raise ``DeviceError`` (or a subclass) naming the device."""

    name: str = "device"
    address: str = ""
    plugin_name: str = ""
    started_wall_ns: int | None = None
    started_mono_ns: int | None = None
    #: the host clock of the receive times when it is not the machine's monotonic clock (a
    #: simulator on a ``devices.sim.loop.VirtualClock``); whoever records the device must then
    #: run on it too. None: ``time.monotonic_ns``.
    host_clock: Any = None

    @property
    @abc.abstractmethod
    def identity(self) -> Identity:
        """Device id, product code and firmware read during the handshake."""

    @property
    def header(self) -> bytes:
        """Bytes to put first in a raw log (the Configuration message for Xsens devices)."""
        return b""

    @abc.abstractmethod
    def configure(self, config: StreamConfig) -> StreamConfig:
        """Apply ``config``; returns what the device really uses (equal to ``config``)."""

    @abc.abstractmethod
    def start(self) -> None:
        """Enter measurement; from now on ``read`` returns batches."""

    @abc.abstractmethod
    def read(self, timeout: float = 0.0) -> list[Batch]:
        """Batches received since the last call (waits up to ``timeout`` s for the first).

        Raises ``DeviceDisconnected`` once the queued batches are consumed after the link broke.
        """

    @abc.abstractmethod
    def stop(self) -> None:
        """Leave measurement (back to configuration mode); reading stops."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the port; safe to call twice."""

    def reconnect(self, timeout: float = 2.0) -> bool:
        """Try once to reopen a device that disconnected and restart streaming with the same
        configuration; True when it streams again. Plugins that cannot reconnect return False."""
        return False

    def stats(self) -> dict[str, Any]:
        """Counters of the link (bytes, reads, ...); plugin specific."""
        return {}

    def __enter__(self) -> Device:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class DevicePlugin(abc.ABC):
    """A kind of hardware: finds devices and opens them."""

    name: str = ""

    @abc.abstractmethod
    def discover(self) -> list[DeviceInfo]:
        """Devices of this kind attached now (never raises for missing hardware)."""

    @abc.abstractmethod
    def open(self, address: str, **options: Any) -> Device:
        """Open and handshake ``address``; raises ``DeviceError`` / ``DeviceTimeout``."""

    def handles(self, address: str) -> bool:
        """Whether ``address`` looks like one of this plugin's addresses."""
        return False


def load_plugins() -> dict[str, DevicePlugin]:
    """Instantiate every plugin registered under ``armtrack.devices``, keyed by entry-point name.

    A plugin that fails to import is skipped (its error is kept in ``load_plugins.errors``) so a
    broken third-party plugin cannot stop recording with the others.
    """
    plugins: dict[str, DevicePlugin] = {}
    errors: dict[str, str] = {}
    eps = list(metadata.entry_points(group=ENTRY_POINT_GROUP))
    have = {ep.name for ep in eps}
    # built-in plugins added after an editable install was made are not registered in its
    # metadata until the next `pip install -e .`: load them from their module all the same
    eps += [
        metadata.EntryPoint(name, value, ENTRY_POINT_GROUP)
        for name, value in BUILTIN_PLUGINS.items()
        if name not in have
    ]
    for ep in eps:
        try:
            cls = ep.load()
            plugin = cls()
        except Exception as exc:  # a plugin from outside may be broken in any way
            errors[ep.name] = f"{type(exc).__name__}: {exc}"
            continue
        plugin.name = plugin.name or ep.name
        plugins[ep.name] = plugin
    load_plugins.errors = errors  # type: ignore[attr-defined]
    return plugins


def open_device(address: str, plugin: str | None = None, **options: Any) -> Device:
    """Open ``address`` with the named plugin, or the first plugin that ``handles`` it."""
    plugins = load_plugins()
    if plugin is not None:
        if plugin not in plugins:
            raise DeviceError(
                f"no device plugin named {plugin!r} (installed: {', '.join(sorted(plugins))})"
            )
        return plugins[plugin].open(address, **options)
    for name in ("sim", "xsens-usb", *sorted(plugins)):
        p = plugins.get(name)
        if p is not None and p.handles(address):
            return p.open(address, **options)
    if "xsens-serial" in plugins:
        return plugins["xsens-serial"].open(address, **options)
    raise DeviceError(f"no device plugin can open {address!r}")


def close_quietly(devices: Iterable[Device]) -> None:
    """Stop and close every device, ignoring their errors.

    For shutdown paths, where the error that ended the run (if any) has already been reported and
    one device failing to stop must not keep the others open.
    """
    for dev in devices:
        with contextlib.suppress(Exception):
            dev.stop()
        with contextlib.suppress(Exception):
            dev.close()
