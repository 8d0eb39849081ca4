#!/usr/bin/env python3
"""Reads a simulated trace.parquet with pandas (pyarrow engine) and with polars, as a user
would, and checks it against trace.csv of the same run (the Rust side's exact numbers):
column names and order, dtypes (float64 for time and positions, float32 for the rest, uint8
for the vehicle), row count, values (float64 columns exactly, float32 ones as the CSV value
rounded to float32), and the file metadata (the run id of summary.json).

usage: trace_parquet.py TRACE.PARQUET TRACE.CSV RUN_ID
Prints "trace_parquet: ok" and exits non-zero on any failure.
"""
import sys

import numpy as np
import pandas as pd
import polars as pl
import pyarrow.parquet as pq

FLOAT64 = {"t_s", "x_m", "y_m", "z_m", "ref_x_m", "ref_y_m", "ref_z_m", "cmd_x_m", "cmd_y_m", "cmd_z_m"}


def fail(message: str) -> None:
    print(f"trace_parquet: FAIL: {message}")
    sys.exit(1)


def check_pandas(parquet_path: str, csv: pd.DataFrame) -> pd.DataFrame:
    frame = pd.read_parquet(parquet_path, engine="pyarrow")
    if list(frame.columns) != list(csv.columns):
        fail(f"pandas columns {list(frame.columns)} != CSV header {list(csv.columns)}")
    if len(frame) != len(csv):
        fail(f"pandas reads {len(frame)} rows, the CSV has {len(csv)}")
    for name in frame.columns:
        want = "uint8" if name == "vehicle" else "float64" if name in FLOAT64 else "float32"
        if str(frame[name].dtype) != want:
            fail(f"column {name}: pandas dtype {frame[name].dtype}, expected {want}")
        exact = csv[name].to_numpy().astype(want)
        if not np.array_equal(frame[name].to_numpy(), exact, equal_nan=True):
            worst = np.nanmax(np.abs(frame[name].to_numpy().astype("float64") - csv[name].to_numpy()))
            fail(f"column {name}: values differ from the CSV's (rounded to {want}) by up to {worst}")
    return frame


def check_polars(parquet_path: str, frame: pd.DataFrame) -> None:
    table = pl.read_parquet(parquet_path)
    if table.columns != list(frame.columns) or table.height != len(frame):
        fail(f"polars reads {table.height} rows of {table.columns}")
    types = {"t_s": pl.Float64, "vehicle": pl.UInt8, "qw": pl.Float32, "x_m": pl.Float64, "cmd_p1": pl.Float32}
    for name, want in types.items():
        if table.schema[name] != want:
            fail(f"column {name}: polars dtype {table.schema[name]}, expected {want}")
    last = len(frame) - 1
    for name in ["t_s", "vehicle", "x_m", "qx", "s6"]:
        got, want = table[name][last], frame[name].iloc[last]
        if got != want:
            fail(f"polars {name}[{last}] = {got}, pandas {want}")
    per_vehicle = table.group_by("vehicle").len().sort("vehicle")
    if per_vehicle["len"].to_list() != [len(frame) // 3] * 3:
        fail(f"rows per vehicle: {per_vehicle}")


def main() -> int:
    parquet_path, csv_path, run_id = sys.argv[1], sys.argv[2], sys.argv[3]
    # pandas 3 parses floats exactly by default; older versions do when asked.
    exact = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
    csv = pd.read_csv(csv_path, **exact)
    frame = check_pandas(parquet_path, csv)
    check_polars(parquet_path, frame)
    metadata = pq.read_metadata(parquet_path).metadata or {}
    if metadata.get(b"formation.run_id", b"").decode() != run_id:
        fail(f"formation.run_id {metadata.get(b'formation.run_id')} != {run_id}")
    if metadata.get(b"formation.source") != b"simulate" or metadata.get(b"formation.guidance") != b"gsmc":
        fail(f"metadata {metadata}")
    print(f"rows {len(frame)}, columns {len(frame.columns)}")
    print("trace_parquet: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
