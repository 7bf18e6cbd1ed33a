"""XDF import (app.lsl.xdf_import): a LabRecorder-style file with armtrack's streams becomes a
session that reads back, synchronises and inspects like a recorded one.

The XDF file is written here chunk by chunk after the XDF 1.0 specification (magic, FileHeader,
StreamHeader, Samples, StreamFooter chunks; variable-length integers; float32 and string
samples with a time stamp each), without LabRecorder's clock offset and boundary chunks; a real
LabRecorder file is imported in test_xdf_labrecorder.py.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyxdf", reason="pyxdf (the lsl extra) is not installed")

from app.cli import main
from app.lsl.outlets import IMU_CHANNELS
from app.session.reader import load_session

SEGMENTS = ("upper", "forearm")


def _varlen(n: int) -> bytes:
    if n < 256:
        return b"\x01" + bytes([n])
    return b"\x04" + struct.pack("<I", n)


def _chunk(tag: int, content: bytes) -> bytes:
    return _varlen(len(content) + 2) + struct.pack("<H", tag) + content


def _header(sid: int, name: str, kind: str, n: int, rate: float, fmt: str, extra: str) -> bytes:
    xml = (
        f'<?xml version="1.0"?><info><name>{name}</name><type>{kind}</type>'
        f"<channel_count>{n}</channel_count><nominal_srate>{rate}</nominal_srate>"
        f"<channel_format>{fmt}</channel_format><source_id>{name}-src</source_id>"
        f"<desc>{extra}</desc></info>"
    )
    return _chunk(2, struct.pack("<I", sid) + xml.encode())


def _numeric(sid: int, t: np.ndarray, x: np.ndarray) -> bytes:
    body = struct.pack("<I", sid) + _varlen(len(t))
    for ti, xi in zip(t, x.astype("<f4"), strict=True):
        body += b"\x08" + struct.pack("<d", ti) + xi.tobytes()
    return _chunk(3, body)


def _strings(sid: int, t: list[float], texts: list[str]) -> bytes:
    body = struct.pack("<I", sid) + _varlen(len(t))
    for ti, s in zip(t, texts, strict=True):
        b = s.encode()
        body += b"\x08" + struct.pack("<d", ti) + _varlen(len(b)) + b
    return _chunk(3, body)


def _footer(sid: int, t0: float, t1: float, n: int) -> bytes:
    xml = (
        f'<?xml version="1.0"?><info><first_timestamp>{t0}</first_timestamp>'
        f"<last_timestamp>{t1}</last_timestamp><sample_count>{n}</sample_count></info>"
    )
    return _chunk(6, struct.pack("<I", sid) + xml.encode())


CHANNELS = (
    "<channels>"
    + "".join(
        f"<channel><label>{label}</label><unit>{unit}</unit></channel>"
        for label, unit, _ in IMU_CHANNELS
    )
    + "</channels>"
)


def _signals(n: int, phase: float) -> np.ndarray:
    k = np.arange(n)
    acc = np.column_stack([np.zeros(n), 0.5 * np.sin(k / 20 + phase), np.full(n, 9.81)])
    gyr = np.column_stack([np.sin(k / 10 + phase), np.zeros(n), 0.1 * np.cos(k / 7)])
    mag = np.tile([0.4, 0.0, -0.3], (n, 1))
    return np.column_stack([acc, gyr, mag])


def _clock_offsets(sid: int, times: np.ndarray, offsets: np.ndarray) -> bytes:
    """ClockOffset chunks (tag 4) as LabRecorder writes them every 5 s: collection time (on the
    stream's clock: LabRecorder's local_clock() less the offset) and offset (recording host
    minus the stream's host: liblsl's time_correction), float64."""
    return b"".join(
        _chunk(4, struct.pack("<Idd", sid, float(t), float(v)))
        for t, v in zip(times, offsets, strict=True)
    )


def write_xdf(path: Path, *, with_imu: bool = True, drift: float = 0.0) -> dict:
    """Two armtrack IMU streams (5 s at 100 Hz), its markers and a foreign EMG stream. With
    ``drift`` the IMU and marker streams' host runs apart from LabRecorder's: ClockOffset
    chunks say offset(t) = 123 s + drift × (t − t_lsl), and ``truth`` holds the stamps on the
    recording host's clock (sent + offset)."""
    t_lsl = 5000.0
    offset = lambda t: 123.0 + drift * (np.asarray(t) - t_lsl)  # noqa: E731
    n = 500  # 5 s at 100 Hz
    out = b"XDF:" + _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    truth = {}
    sid = 1
    if with_imu:
        for seg, delay in (("upper", 0.0), ("forearm", 0.004)):
            t = t_lsl + delay + np.arange(n) / 100.0
            x = _signals(n, delay * 100)
            acq = (
                f"<acquisition><device_id>DEV{sid}</device_id><subject>X07</subject></acquisition>"
            )
            out += _header(sid, f"armtrack {seg}", "IMU", 9, 100.0, "float32", CHANNELS + acq)
            out += _numeric(sid, t[:250], x[:250]) + _numeric(sid, t[250:], x[250:])
            out += _footer(sid, t[0], t[-1], n)
            if drift:
                ct = t_lsl + np.arange(0.0, 6.0, 1.0)
                out += _clock_offsets(sid, ct, offset(ct))
            truth[seg] = (t + offset(t) if drift else t, x)
            sid += 1
        marks = ["trial t1 start", "trial t1 end"]
        mt = [t_lsl + 1.0, t_lsl + 4.0]
        out += _header(sid, "armtrack markers", "Markers", 1, 0.0, "string", "")
        out += _strings(sid, mt, marks) + _footer(sid, mt[0], mt[1], 2)
        if drift:
            ct = t_lsl + np.arange(0.0, 6.0, 1.0)
            out += _clock_offsets(sid, ct, offset(ct))
            truth["markers"] = np.asarray(mt) + offset(mt)
        sid += 1
    t = t_lsl + np.arange(1000) / 200.0
    out += _header(sid, "EMG amp", "EMG", 2, 200.0, "float32", "")
    out += _numeric(sid, t, np.column_stack([np.sin(t), np.cos(t)]))
    path.write_bytes(out)
    return truth


def test_xdf_import_gives_a_session(tmp_path, capsys):
    xdf = tmp_path / "lab.xdf"
    truth = write_xdf(xdf)
    assert main(["import-xdf", str(xdf), "--out", str(tmp_path / "rec")]) == 0
    folder = Path(capsys.readouterr().out.strip().splitlines()[-1])
    assert folder.name.startswith("X07_")  # the subject the streams carry
    assert (folder / "recording.xdf").read_bytes() == xdf.read_bytes()  # kept verbatim
    meta = json.loads((folder / "session.json").read_text())
    assert meta["trials"] == [{"name": "t1", "start_s": 1.0, "end_s": 4.0}]
    s = load_session(folder)
    for seg, (t, x) in truth.items():
        d = s.devices[seg]
        np.testing.assert_allclose(d.samples.acc, x[:, :3], atol=1e-5)
        np.testing.assert_allclose(d.samples.gyr, x[:, 3:6], atol=1e-6)
        np.testing.assert_allclose(d.receive_s, t - 5000.0, atol=1e-9)
        assert d.device_id == ("DEV1" if seg == "upper" else "DEV2")
    part = s.devices["forearm"].trial("t1")
    assert len(part.samples) == 300  # 1 s .. 4 s at 100 Hz (the forearm 4 ms late)
    assert main(["inspect", str(folder), "--json"]) == 0
    devs = json.loads(capsys.readouterr().out)["devices"]
    sync = {d["segment"]: d["sync"] for d in devs}
    # one clock (LSL): no drift beyond the 0.1 ms tick quantisation over 5 s
    assert abs(sync["upper"]["drift_ppm"]) < 5 and abs(sync["forearm"]["drift_ppm"]) < 5


def test_xdf_without_armtrack_streams_or_not_xdf(tmp_path, capsys):
    xdf = tmp_path / "emg.xdf"
    write_xdf(xdf, with_imu=False)
    assert main(["import-xdf", str(xdf), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no armtrack IMU streams" in err and "EMG amp" in err
    bad = tmp_path / "bad.xdf"
    bad.write_bytes(b"not an xdf file")
    assert main(["import-xdf", str(bad), "--out", str(tmp_path)]) == 2
    assert "not a readable XDF file" in capsys.readouterr().err


def test_an_imported_xdf_session_processes_and_reviews(tmp_path, capsys):
    """The imported LabRecorder file goes through ``armtrack process`` (with a calibration file:
    the XDF holds no calibration trials) and ``armtrack review`` like a recorded session."""
    from app.calibration.file import Calibration, SensorCalibration, save_calibration
    from app.processing.results import read_results

    xdf = tmp_path / "lab.xdf"
    write_xdf(xdf)
    assert main(["import-xdf", str(xdf), "--out", str(tmp_path / "rec")]) == 0
    folder = Path(capsys.readouterr().out.strip().splitlines()[-1])
    sensors = {seg: SensorCalibration(segment=seg, rotation=np.eye(3)) for seg in SEGMENTS}
    side = json.loads((folder / "session.json").read_text())["side"]
    cal = save_calibration(Calibration(side=side, sensors=sensors), tmp_path / "cal.json")
    assert main(["process", str(folder), "--calibration", str(cal), "--quiet"]) == 0
    ps = read_results(folder)
    (trial,) = [t for t in ps.trials if t.name == "t1"]
    assert trial.has_estimates and trial.time_s[0] >= 1.0 and trial.time_s[-1] <= 4.0
    assert {s.device_id for s in trial.signals} == {"DEV1", "DEV2"}
    assert main(["review", str(folder), "--no-viewer"]) == 0
    assert (folder / "review.rrd").stat().st_size > 0


def test_trials_from_the_calibration_markers():
    """Calibration steps come from ``calibration STEP start/end`` (the session's own step
    times; a later ``withdrawn`` marks the step superseded), and only in files without those
    from the guide's ``go``/``accepted``."""
    from app.lsl.xdf_import import _trials

    exact = [
        (10.0, "calibration calib_forearm go"),
        (18.0, "calibration calib_forearm accepted"),
        (9.0, "calibration calib_forearm start"),  # pushed at acceptance, stamped before
        (17.5, "calibration calib_forearm end"),
        (30.0, "calibration calib_forearm withdrawn"),
        (40.0, "trial pour start"),
        (45.0, "trial pour end"),
    ]
    assert _trials(exact, 5.0) == [
        {"name": "calib_forearm", "start_s": 4.0, "end_s": 12.5, "kind": "calibration",
         "superseded": True},
        {"name": "pour", "start_s": 35.0, "end_s": 40.0},
    ]  # fmt: skip
    older = [(10.0, "calibration calib_forearm go"), (18.0, "calibration calib_forearm accepted")]
    assert _trials(older, 5.0) == [
        {"name": "calib_forearm", "start_s": 5.0, "end_s": 13.0, "kind": "calibration"}
    ]


def test_xdf_import_applies_the_clock_offsets(tmp_path, capsys):
    """armtrack on another host than LabRecorder, whose clock drifts against it (0.2 %,
    exaggerated): the import puts every stamp on the recording host's clock through the
    file's ClockOffset chunks (pyxdf's fit), samples and markers alike."""
    xdf = tmp_path / "two_hosts.xdf"
    truth = write_xdf(xdf, drift=0.002)
    assert main(["import-xdf", str(xdf), "--out", str(tmp_path / "rec")]) == 0
    folder = Path(capsys.readouterr().out.strip().splitlines()[-1])
    meta = json.loads((folder / "session.json").read_text())
    t0 = truth["upper"][0][0]
    assert abs(meta["xdf_t0_s"] - t0) < 1e-6
    s = load_session(folder)
    for seg in ("upper", "forearm"):
        np.testing.assert_allclose(s.devices[seg].receive_s, truth[seg][0] - t0, atol=1e-6)
    (trial,) = meta["trials"]
    got = [trial["start_s"], trial["end_s"]]
    np.testing.assert_allclose(got, truth["markers"] - t0, atol=1e-6)
    assert abs(got[1] - got[0] - 3.0 * 1.002) < 1e-6  # 3 s of the drifting clock
