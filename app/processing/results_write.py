"""``write_results``: ``SESSION/processed/`` written completely or not at all (a temporary
folder renamed into place, the manifest with every file's size and sha256 written last; the same
ProcessedSession gives the same bytes)."""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from app.atomic import fsync_dir, write_bytes_atomic
from app.errors import UserError
from app.processing.folder import (
    FORMAT_VERSION,
    MANIFEST,
    REPORT,
    RESULTS_DIRNAME,
    file_sha256,
    results_dir,
    trial_file_stem,
)
from app.processing.model import SEGMENTS, VARIANTS, ProcessedSession, TrialResult
from app.processing.report import render_report
from app.processing.tables import table_format, write_trial_csv, write_trial_parquet

__all__ = ["write_results"]


def _trial_arrays(trial: TrialResult) -> dict[str, Any]:
    """The trial's arrays as written (float64; float32 estimates and signals read from the raw
    log are converted or read a block at a time while writing: ``streamed_files.as_float64``)."""
    from app.processing.streamed_files import as_float64

    arrays: dict[str, Any] = {"time_s": as_float64(trial.time_s)}
    if trial.has_estimates:
        for var in VARIANTS:
            est = trial.estimate(var)
            for seg in SEGMENTS:
                arrays[f"q_{seg}_{var}"] = as_float64(est.quats[seg])
            for a, v in est.angles.as_dict().items():
                arrays[f"{a}_{var}_deg"] = as_float64(v)
    for i, s in enumerate(trial.signals):
        arrays[f"dev{i}_time_s"] = as_float64(s.time_s)
        arrays[f"dev{i}_acc"] = as_float64(s.acc)
        arrays[f"dev{i}_gyr"] = as_float64(s.gyr)
        if s.mag is not None:
            arrays[f"dev{i}_mag"] = as_float64(s.mag)
        if s.xsens_quat is not None:
            arrays[f"dev{i}_xsens_quat"] = as_float64(s.xsens_quat)
    return arrays


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_results(session_dir: Path, ps: ProcessedSession) -> Path:
    """Write ``SESSION/processed/`` completely or not at all; returns the folder.

    Files go into a hidden temporary folder beside it, the manifest last; the folder then replaces
    any earlier results with two renames. Writing the same ProcessedSession again gives the same
    bytes. Raises UserError if the session folder cannot be written.
    """
    session_dir = Path(session_dir)
    ps.validate()
    final = results_dir(session_dir)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = session_dir / f".{RESULTS_DIRNAME}.tmp-{tag}"
    try:
        tmp.mkdir(parents=False)
        files: dict[str, dict[str, Any]] = {}
        trials_meta = []
        for i, trial in enumerate(ps.trials):
            stem = trial_file_stem(i, trial.name)
            npz = tmp / f"{stem}.npz"
            _write_npz(npz, _trial_arrays(trial))
            entry: dict[str, Any] = {"npz": npz.name}
            if trial.has_estimates and table_format(trial) == "csv":
                csv = tmp / f"{stem}.csv"
                write_trial_csv(csv, trial)
                entry["csv"] = entry["table"] = csv.name
            elif trial.has_estimates:
                table = tmp / f"{stem}.parquet"
                write_trial_parquet(table, trial)
                entry["table"] = table.name
            trials_meta.append(
                {
                    "name": trial.name,
                    "kind": trial.kind,
                    "start_s": trial.start_s,
                    "end_s": trial.end_s,
                    "samples": len(trial.time_s),
                    "has_estimates": trial.has_estimates,
                    "devices": [
                        {
                            "device_id": s.device_id,
                            "segment": s.segment,
                            "has_mag": s.mag is not None,
                            "has_xsens_quat": s.xsens_quat is not None,
                        }
                        for s in trial.signals
                    ],
                    "steps": [
                        {"name": s.name, "start_s": s.start_s, "end_s": s.end_s}
                        for s in trial.steps
                    ],
                    "figures": trial.figures,
                    **entry,
                }
            )
        if ps.exposure:
            from app.processing.exposure import EXPOSURE_FILE, exposure_document

            doc = _jsonable(exposure_document(ps.exposure))
            text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
            write_bytes_atomic(tmp / EXPOSURE_FILE, text.encode())
        report = tmp / REPORT
        write_bytes_atomic(report, render_report(ps).encode())
        for p in sorted(tmp.iterdir()):
            files[p.name] = {"bytes": p.stat().st_size, "sha256": file_sha256(p)}
        manifest = {
            "format": "armtrack-processed",
            "format_version": FORMAT_VERSION,
            "software_version": ps.software_version,
            "session": {
                "name": ps.info.name,
                "subject": ps.info.subject,
                "side": ps.info.side,
                "start_time": ps.info.start_time,
                "devices": ps.info.devices,
                "extra": ps.info.extra,
            },
            "calibrations": {
                seg: {
                    "device_id": c.device_id,
                    "R_SF": np.asarray(c.R_SF, dtype=float).tolist(),
                    "quality": c.quality,
                    "source": c.source,
                }
                for seg, c in ps.calibrations.items()
            },
            "sync": ps.sync,
            "parameters": ps.parameters,
            "trials": trials_meta,
            "files": files,
        }
        text = json.dumps(_jsonable(manifest), indent=1, allow_nan=False) + "\n"
        write_bytes_atomic(tmp / MANIFEST, text.encode())
        fsync_dir(tmp)
        old = None
        if final.exists():
            old = session_dir / f".{RESULTS_DIRNAME}.old-{tag}"
            os.replace(final, old)
        os.replace(tmp, final)
        fsync_dir(session_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise UserError(
            f"cannot write the results into {session_dir}: {exc.strerror or exc}"
        ) from None
    except BaseException:  # e.g. a raw log that changed while its signals were written
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def _write_npz(path: Path, arrays: dict[str, Any]) -> None:
    from app.processing.streamed_files import write_npz

    write_npz(path, arrays)
