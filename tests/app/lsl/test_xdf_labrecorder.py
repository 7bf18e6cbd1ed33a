"""XDF import of a real LabRecorder file: ``data/labrecorder_armtrack.xdf``, recorded by
LabRecorder's own recorder (LabRecorderCLI) from ``armtrack record --sim --calibrate --yes
--lsl`` and a foreign EMG stream on loopback (how: ``data/record_labrecorder_xdf.py``).
``data/labrecorder_armtrack.session.json`` and ``.calibration.json`` are what armtrack itself
stored of that recording (its session.json and the guide's calibration), to check the import
against. The file is fixed, so every figure below is deterministic."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyxdf", reason="pyxdf (the lsl extra) is not installed")

from app.cli import main
from app.session.reader import load_session

DATA = Path(__file__).parent / "data"
XDF = DATA / "labrecorder_armtrack.xdf"
ORIG = json.loads((DATA / "labrecorder_armtrack.session.json").read_text())
TAGS = {1: "FileHeader", 2: "StreamHeader", 3: "Samples", 4: "ClockOffset", 5: "Boundary"}
TAGS[6] = "StreamFooter"


def _chunks(data: bytes, ends: list[int] | None = None) -> list[tuple[str, bytes]]:
    """(tag name, content) of every chunk of an XDF file (XDF 1.0: variable-length sizes);
    ``ends`` gets the offset one past each chunk."""
    assert data[:4] == b"XDF:"
    pos, out = 4, []
    while pos < len(data):
        nb = data[pos]
        size = int.from_bytes(data[pos + 1 : pos + 1 + nb], "little")
        pos += 1 + nb
        (tag,) = struct.unpack("<H", data[pos : pos + 2])
        out.append((TAGS[tag], data[pos + 2 : pos + size]))
        pos += size
        if ends is not None:
            ends.append(pos)
    return out


def _headers_only(data: bytes) -> bytes:
    """The file up to the end of its last StreamHeader (LabRecorder stopped before a sample)."""
    ends: list[int] = []
    kinds = [k for k, _ in _chunks(data, ends)]
    return data[: ends[max(i for i, k in enumerate(kinds) if k == "StreamHeader")]]


def _samples_per_stream(data: bytes) -> dict[str, tuple[int, int]]:
    """Per stream name: (samples in its Samples chunks, the sample_count of its footer)."""
    chunks = _chunks(data)
    names = {
        struct.unpack("<I", c[:4])[0]: re.search(r"<name>(.*?)</name>", c[4:].decode())[1]
        for k, c in chunks
        if k == "StreamHeader"
    }
    counts = dict.fromkeys(names, 0)
    footer = {}
    for k, c in chunks:
        sid = struct.unpack("<I", c[:4])[0] if len(c) >= 4 else None
        if k == "Samples":
            nb = c[4]
            counts[sid] += int.from_bytes(c[5 : 5 + nb], "little")
        elif k == "StreamFooter":
            footer[sid] = int(re.search(r"<sample_count>(\d+)", c[4:].decode())[1])
    return {names[i]: (counts[i], footer[i]) for i in names}


def _import(tmp_path: Path, capsys, xdf: Path = XDF) -> tuple[int, Path | None, str]:
    code = main(["import-xdf", str(xdf), "--out", str(tmp_path / "rec")])
    out = capsys.readouterr()
    folder = Path(out.out.strip().splitlines()[-1]) if code == 0 else None
    return code, folder, out.err


def _lsl_time(session_s: float) -> float:
    """The original session's seconds on the LSL clock (its session.json's lsl_outlets)."""
    off = ORIG["lsl_outlets"]["lsl_minus_monotonic_s"]
    return session_s + ORIG["t0_mono_ns"] / 1e9 + off


def test_the_file_is_what_labrecorder_writes():
    """What makes it a LabRecorder file (and so what the import below copes with): clock
    offset chunks every 5 s and boundary chunks every 10 s between the samples, a footer per
    stream with first/last time stamp, sample count and the clock offsets, stream headers as
    liblsl describes a stream (uid, hostname, session id, ports), and four streams: armtrack's
    two IMU streams and its markers, and a foreign EMG stream."""
    chunks = _chunks(XDF.read_bytes())
    kinds = [k for k, _ in chunks]
    assert kinds[0] == "FileHeader" and kinds.count("StreamHeader") == 4
    assert kinds.count("StreamFooter") == 4 and kinds[-4:] == ["StreamFooter"] * 4
    assert kinds.count("ClockOffset") >= 4 * 5 and kinds.count("Boundary") >= 2
    headers = [c[4:].decode() for k, c in chunks if k == "StreamHeader"]
    names = sorted(re.search(r"<name>(.*?)</name>", h).group(1) for h in headers)
    assert names == ["EMG amp", "armtrack forearm", "armtrack markers", "armtrack upper"]
    for h in headers:
        for tag in ("uid", "hostname", "session_id", "created_at", "v4data_port"):
            assert f"<{tag}>" in h or f"<{tag} />" in h, (tag, h[:200])
    for footer in (c[4:].decode() for k, c in chunks if k == "StreamFooter"):
        for tag in ("first_timestamp", "last_timestamp", "sample_count", "clock_offsets"):
            assert f"<{tag}>" in footer


def test_a_labrecorder_file_imports_as_the_session_it_recorded(tmp_path, capsys):
    """``armtrack import-xdf`` on the real file: the session it makes has the recording's
    subject, device ids and trials (the three calibration steps from their start/end markers,
    the trial from its markers) at the times armtrack stored for them, and every sample of the
    footers' counts."""
    code, folder, err = _import(tmp_path, capsys)
    assert code == 0, err
    assert "warning" not in err  # a complete file: nothing to say
    assert (folder / "recording.xdf").read_bytes() == XDF.read_bytes()
    meta = json.loads((folder / "session.json").read_text())
    assert meta["subject"] == ORIG["subject"] == "LR01" and meta["complete"]
    ids = {d["segment"]: d["id"] for d in meta["devices"]}
    assert ids == {d["segment"]: d["id"] for d in ORIG["devices"]}
    assert [t["name"] for t in meta["trials"]] == [t["name"] for t in ORIG["trials"]]
    for mine, orig in zip(meta["trials"], ORIG["trials"], strict=True):
        assert mine.get("kind") == orig.get("kind")
        for key in ("start_s", "end_s"):  # on LabRecorder's clock, its offsets applied (~50 us)
            assert abs(mine[key] + meta["xdf_t0_s"] - _lsl_time(orig[key])) < 2e-4
    # the first calibration step began before LabRecorder joined (start < the first sample)
    assert meta["trials"][0]["start_s"] < 0 < meta["trials"][0]["end_s"]
    sent = _samples_per_stream(XDF.read_bytes())
    s = load_session(folder)
    for seg, d in s.devices.items():
        assert len(d.samples) == sent[f"armtrack {seg}"][0] > 2800  # every sample in the file
        # LabRecorder's footer count leaves out the first sample (it counts after the first pull)
        assert sent[f"armtrack {seg}"][1] == len(d.samples) - 1
        assert np.isfinite(d.samples.acc).all() and np.isfinite(d.samples.gyr).all()
        assert np.all(np.diff(d.receive_s) > 0)
    assert main(["inspect", str(folder), "--json"]) == 0


def test_a_labrecorder_file_processes_with_its_own_calibration_steps(tmp_path, capsys):
    """``armtrack process`` of the imported file needs no calibration file: the steps LabRecorder
    recorded calibrate it, and give the calibration the guide computed live (within 1°; the
    forearm's offline method differs and the file lacks its first 1.1 s) and the trial's
    angles; the forearm's dropout shows as missing samples."""
    from app.calibration.file import load_calibration
    from app.calibration.session import rotation_error_deg
    from app.processing.results import read_results

    code, folder, err = _import(tmp_path, capsys)
    assert code == 0, err
    assert main(["process", str(folder), "--quiet"]) == 0
    ps = read_results(folder)
    live = load_calibration(DATA / "labrecorder_armtrack.calibration.json")
    for seg, cal in ps.calibrations.items():
        assert cal.source.startswith("session trial")
        orig = live.rotation("upper" if seg == "upper_arm" else seg)
        assert rotation_error_deg(cal.R_SF, orig) < 1.0, (seg, rotation_error_deg(cal.R_SF, orig))
    (trial,) = [t for t in ps.trials if t.name == "trial1"]
    assert trial.has_estimates
    report = (folder / "processed" / "report.txt").read_text()
    assert "the forearm sensor has 589 of 603 expected samples" in report
    assert main(["review", str(folder), "--no-viewer"]) == 0


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_cut_labrecorder_file_imports_what_it_holds_and_says_so(tmp_path, capsys):
    """A LabRecorder file cut short (the recorder killed, a copy interrupted): no footers. The
    import keeps what it holds, says so in one line and marks the session incomplete."""
    data = XDF.read_bytes()
    cut = tmp_path / "cut.xdf"
    cut.write_bytes(data[: int(len(data) * 0.9)])
    code, folder, err = _import(tmp_path, capsys, cut)
    assert code == 0, err
    line = _one_line(err)
    assert line.startswith("armtrack: warning: cut.xdf ends before LabRecorder closed")
    meta = json.loads((folder / "session.json").read_text())
    assert not meta["complete"] and meta["import_warnings"] == [line.split("warning: ", 1)[1]]
    s = load_session(folder)
    assert 0.8 * 2900 < len(s.devices["upper"].samples) < 2900


@pytest.mark.parametrize(
    ("what", "damage", "says"),
    [
        ("inside its first stream header", lambda d: d[:300], "not a readable XDF file"),
        ("before any sample", _headers_only, "holds no samples (the file ends before"),
        ("a broken header XML", lambda d: d.replace(b"<channel_count>", b"<channel_cnt>", 1),
         "not a readable XDF file"),
        ("not XDF at all", lambda d: b"\x89PNG\r\n\x1a\n" + d[8:200], "not a readable XDF file"),
        ("empty", lambda d: b"", "not a readable XDF file"),
    ],
)  # fmt: skip
def test_a_damaged_labrecorder_file_gets_one_line(tmp_path, capsys, what, damage, says):
    bad = tmp_path / "bad.xdf"
    bad.write_bytes(damage(XDF.read_bytes()))
    code, _, err = _import(tmp_path, capsys, bad)
    assert code == 2, (what, err)
    line = _one_line(err)
    assert line.startswith(f"armtrack: error: {bad}") and says in line, (what, line)
    assert not (tmp_path / "rec").exists() or not any((tmp_path / "rec").iterdir())
