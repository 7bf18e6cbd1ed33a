"""The processed session in memory and on disk: per-trial tables, arrays and a report.

The parts live in modules named for what they do; this module gathers their public names, as
before (``from app.processing.results import ...`` keeps working):

- ``app.processing.model``: the data model (``ProcessedSession``, ``TrialResult``, ``Estimate``,
  ``ElbowAngles``, ``DeviceSignals``, ``CalibrationResult``, ``SessionInfo``, ``Step``) and its
  conventions (time, quaternions, frames, units, angles);
- ``app.processing.derived``: figures derived from the estimates (RMS, heading correction,
  constraint held, upper-arm elevation, the Xsens orientation as a segment's, wall clock);
- ``app.processing.tables``: the trial table (CSV, Parquet);
- ``app.processing.folder``: the names of ``processed/`` and the checksums;
- ``app.processing.results_write`` / ``app.processing.results_read``: the folder written
  completely or not at all, and read back with every checksum verified;
- ``app.processing.stale``: whether stored results are older than their session;
- ``app.processing.report``: ``report.txt``.

On disk (``SESSION/processed/``, see docs/formats/processed-results.md)::

    manifest.json         written last: format version, metadata, calibrations, sync report,
                          parameters, trials and their steps, every file with size and sha256
    report.txt            human-readable summary
    exposure.json         exposure figures of every task trial (app.processing.exposure)
    NN_<trial>.npz        every array of trial NN (time, quaternions, angles, raw signals)
    NN_<trial>.csv        the table of trial NN (only trials with orientation estimates)
    NN_<trial>.parquet    the same table for trials over 10 minutes (PARQUET_AFTER_S)

The folder is written under a temporary name and renamed into place when complete, so a folder
called ``processed`` always holds a complete set; the reader checks the manifest's checksums.
"""

from __future__ import annotations

from app.processing import model as _model
from app.processing.derived import (
    constraint_held,
    heading_correction_deg,
    rms,
    upper_arm_elevation_deg,
    wall_clock,
    xsens_segment_estimate,
)
from app.processing.folder import FORMAT_VERSION, RESULTS_DIRNAME, results_dir, trial_file_stem
from app.processing.model import *  # noqa: F403  (the data model: every name of model.__all__)
from app.processing.report import render_report
from app.processing.results_read import read_results
from app.processing.results_write import write_results
from app.processing.stale import input_fingerprint, stale_warnings
from app.processing.tables import (
    CSV_COLUMNS_DOC,
    PARQUET_AFTER_S,
    csv_columns,
    read_trial_csv,
    read_trial_table,
    write_trial_csv,
)

__all__ = [
    *_model.__all__,
    "CSV_COLUMNS_DOC",
    "FORMAT_VERSION",
    "PARQUET_AFTER_S",
    "RESULTS_DIRNAME",
    "constraint_held",
    "csv_columns",
    "heading_correction_deg",
    "input_fingerprint",
    "read_results",
    "read_trial_csv",
    "read_trial_table",
    "render_report",
    "results_dir",
    "rms",
    "stale_warnings",
    "trial_file_stem",
    "upper_arm_elevation_deg",
    "wall_clock",
    "write_results",
    "write_trial_csv",
    "xsens_segment_estimate",
]
