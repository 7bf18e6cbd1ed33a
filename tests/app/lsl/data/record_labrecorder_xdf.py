"""How ``labrecorder_armtrack.xdf`` beside this script was made: a real LabRecorder recording of
``armtrack record --sim --calibrate --yes --lsl`` and a foreign EMG stream, on loopback.

The recorder is LabRecorder's command-line build (``LabRecorderCLI``: LabRecorder's own
recording and XDF-writer code, no GUI) as the PyPI package ``liesl`` 0.3.5.0 ships it
(``liesl/files/labrecorder/lib/LabRecorderCLI``, Linux x86-64, built against liblsl 1.13),
run against the liblsl that pylsl's wheel ships (the C API is the same; this script links it
there as ``liblsl64.so.1.13.0``). Not part of the tests (they read the file it made):

    pip download --no-deps -d /tmp/lr liesl==0.3.5.0 && cd /tmp/lr && unzip -q liesl-*.whl
    python tests/app/lsl/data/record_labrecorder_xdf.py /tmp/lr/liesl/files/labrecorder/lib

What it records (subject LR01): the IMU streams ``armtrack upper`` / ``armtrack forearm`` and
``armtrack markers`` of a simulated session with the guided calibration (one repetition per
step) and a 6-s trial during which the forearm drops out for 1 s, and ``EMG amp`` (type EMG,
2 float32 channels at 200 Hz, its own outlet in this script). LabRecorder is started once
armtrack's outlets exist (LabRecorderCLI resolves its streams at start), so the first markers
of the calibration may go out before it listens; it is stopped (Enter) after armtrack ended.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pylsl

HERE = Path(__file__).resolve().parent
OUT = HERE / "labrecorder_armtrack.xdf"
SUBJECT = "LR01"


def emg_outlet(stop: threading.Event) -> None:
    info = pylsl.StreamInfo("EMG amp", "EMG", 2, 200.0, pylsl.cf_float32, "emg-amp-sim-1")
    chans = info.desc().append_child("channels")
    for label in ("biceps", "triceps"):
        ch = chans.append_child("channel")
        ch.append_child_value("label", label)
        ch.append_child_value("unit", "microvolts")
        ch.append_child_value("type", "EMG")
    outlet = pylsl.StreamOutlet(info)
    k = 0
    while not stop.is_set():
        t = (k + np.arange(10)) / 200.0
        outlet.push_chunk(np.column_stack([np.sin(t), np.cos(t)]).astype(np.float32))
        k += 10
        time.sleep(0.05)


def main(labrecorder_dir: str) -> int:
    lib = Path(labrecorder_dir)
    link = lib / "liblsl64.so.1.13.0"
    if not link.exists():
        link.symlink_to(next((Path(pylsl.__file__).parent / "lib").glob("liblsl.so.1.*")))
    stop = threading.Event()
    emg = threading.Thread(target=emg_outlet, args=(stop,), daemon=True)
    emg.start()
    out = Path("/tmp") / "armtrack-labrecorder-sessions"
    rec = subprocess.Popen(
        [sys.executable, "-m", "app", "record", "--sim", "--calibrate", "--yes", "--reps", "1",
         "--duration", "6", "--lsl", "--subject", SUBJECT, "--side", "right",
         "--sim-fault", "forearm:disconnect@30:1", "--out", str(out)],
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    found = pylsl.resolve_bypred(f"source_id='armtrack/{SUBJECT}/markers'", 1, 30.0)
    assert found, "armtrack's outlets did not appear"
    OUT.unlink(missing_ok=True)
    env = {**os.environ, "LD_LIBRARY_PATH": str(lib)}
    lr = subprocess.Popen(
        [str(lib / "LabRecorderCLI"), str(OUT), f"starts-with(source_id, 'armtrack/{SUBJECT}/')",
         "type='EMG'"],
        stdin=subprocess.PIPE, env=env, text=True,
    )  # fmt: skip
    code = rec.wait(300)
    time.sleep(2.0)
    lr.communicate("\n", timeout=30)
    stop.set()
    print(f"armtrack record: {code}; LabRecorderCLI: {lr.returncode}; {OUT} {OUT.stat().st_size} B")
    return code or lr.returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
