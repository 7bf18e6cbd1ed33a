"""Result files written straight into their atomic temporary file, without copies in memory.

An 8-h trial's arrays are ~1 GB; the writers here never build the file in memory first (no
``BytesIO`` of the whole file, no table of every column at once): the ``.npz`` members are
written one after another into the file (``app.atomic.write_atomic``, so an interrupted write
leaves no file that looks complete), and the Parquet table is written in row groups of
``PARQUET_ROWS`` rows, each built from the trial's arrays for its rows only.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import BinaryIO, Protocol

import numpy as np

from app.atomic import write_atomic

__all__ = [
    "PARQUET_ROWS",
    "AsFloat64",
    "Blocks",
    "as_float64",
    "write_npz",
    "write_parquet_columns",
]

#: rows per Parquet row group (and per slice of the arrays held at once while writing)
PARQUET_ROWS = 1 << 18


class Blocks(Protocol):
    """An array written a block of rows at a time: ``shape``, ``dtype`` and ``blocks(rows)``
    (its rows in order, ``rows`` at a time; e.g. ``app.session.streamed.FrameColumn``)."""

    shape: tuple[int, ...]

    @property
    def dtype(self) -> np.dtype: ...

    def blocks(self, rows: int) -> Iterator[np.ndarray]: ...


class AsFloat64:
    """``arr`` as float64 for writing, converted a block of rows at a time (a float32 array of
    an 8-h trial is not copied whole)."""

    def __init__(self, arr: np.ndarray) -> None:
        self.arr = arr
        self.shape = tuple(arr.shape)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float64)

    def blocks(self, rows: int) -> Iterator[np.ndarray]:
        for a in range(0, self.shape[0], rows):
            yield np.asarray(self.arr[a : a + rows], dtype=np.float64)


def as_float64(arr) -> np.ndarray | AsFloat64 | Blocks:
    """``arr`` to be written as float64: a float64 array as it is, blocks as they come (their
    dtype must be float64), anything else converted block by block (``AsFloat64``)."""
    if hasattr(arr, "blocks"):
        if np.dtype(arr.dtype) != np.float64:
            raise TypeError(f"as_float64: blocks of {arr.dtype}")
        return arr
    a = np.asarray(arr)
    return a if a.dtype == np.float64 else AsFloat64(a)


def write_npz(path: Path, arrays: Mapping[str, np.ndarray | Blocks]) -> None:
    """``arrays`` as an uncompressed ``.npz`` (``np.load`` reads it), written atomically.

    Fixed zip timestamps, so the same arrays give the same bytes (``np.savez`` stamps "now").
    Each array is written from its own memory (a contiguous one without a copy); a ``Blocks``
    (an ``AsFloat64``, a column read from a raw log) ``PARQUET_ROWS`` rows at a time, with the
    same bytes as the whole array would give."""

    def write(fh: BinaryIO) -> None:
        with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_STORED) as zf:
            for key, arr in arrays.items():
                info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                with zf.open(info, "w", force_zip64=True) as f:
                    if not hasattr(arr, "blocks"):
                        a = np.ascontiguousarray(arr)
                        np.lib.format.write_array(f, a, allow_pickle=False)
                        continue
                    dtype = np.dtype(arr.dtype)
                    header = {
                        "descr": np.lib.format.dtype_to_descr(dtype),
                        "fortran_order": False,
                        "shape": tuple(arr.shape),
                    }
                    np.lib.format.write_array_header_1_0(f, header)
                    rows = 0
                    for blk in arr.blocks(PARQUET_ROWS):
                        blk = np.ascontiguousarray(blk, dtype=dtype)
                        rows += blk.shape[0]
                        f.write(memoryview(blk).cast("B"))
                    if rows != (arr.shape[0] if arr.shape else 1):
                        raise ValueError(f"write_npz: {key} gave {rows} of {arr.shape} rows")

    write_atomic(path, write)


def write_parquet_columns(
    path: Path,
    names: list[str],
    rows: int,
    columns: Callable[[int, int], Iterable[np.ndarray]],
) -> None:
    """A float64 Parquet table (zstd) of ``rows`` rows, written atomically in row groups.

    ``columns(a, b)`` gives the values of rows a..b-1 of every column, in the order of
    ``names`` (each an (b - a,) array)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema([(n, pa.float64()) for n in names])

    def write(fh: BinaryIO) -> None:
        with pq.ParquetWriter(fh, schema, compression="zstd") as w:
            for a in range(0, max(rows, 1), PARQUET_ROWS):
                b = min(rows, a + PARQUET_ROWS)
                cols = [pa.array(np.ascontiguousarray(c, dtype=np.float64)) for c in columns(a, b)]
                w.write_table(pa.Table.from_arrays(cols, schema=schema), row_group_size=b - a)

    write_atomic(path, write)
