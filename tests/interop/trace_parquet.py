#!/usr/bin/env python3
"""Reads a simulated trace.parquet with pandas (pyarrow engine) and with polars, as a user
would, and checks it against trace.csv of the same run (the Rust side's exact numbers):
column names and order, dtypes (float64 for time and positions, float32 for the rest, uint8
for the vehicle), row count, values (float64 columns exactly, float32 ones as the CSV value
rounded to float32), and the file metadata (the run id of summary.json).

With --parts, reads the crash copy of a killed run instead (DIR/trace.parts, docs/TRACE.md)
with pandas, pyarrow.dataset and polars, and checks it is one trace: ROWS rows (what
`formation report` recovered), the 40 columns in order with their dtypes, every part with the
run id, each vehicle's times one step (1 ms) apart from 0 across the part boundaries.

usage: trace_parquet.py TRACE.PARQUET TRACE.CSV RUN_ID
       trace_parquet.py --parts PARTS_DIR ROWS RUN_ID
Prints "trace_parquet: ok" and exits non-zero on any failure.
"""
import glob
import os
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


def check_parts(parts_dir: str, rows: int, run_id: str) -> int:
    import pyarrow.dataset as ds

    parts = sorted(glob.glob(os.path.join(parts_dir, "part-*.parquet")))
    if len(parts) < 2:
        fail(f"{len(parts)} closed parts in {parts_dir}")
    frame = pd.read_parquet(parts_dir, engine="pyarrow")
    table = ds.dataset(parts_dir, format="parquet").to_table()
    lazy = pl.read_parquet(os.path.join(parts_dir, "part-*.parquet"))
    if len(frame) != rows or table.num_rows != rows or lazy.height != rows:
        fail(f"pandas {len(frame)}, pyarrow {table.num_rows}, polars {lazy.height} rows; report recovered {rows}")
    if len(frame.columns) != 40 or frame.columns[0] != "t_s" or frame.columns[-1] != "s6":
        fail(f"columns {list(frame.columns)}")
    for name in frame.columns:
        want = "uint8" if name == "vehicle" else "float64" if name in FLOAT64 else "float32"
        if str(frame[name].dtype) != want:
            fail(f"column {name}: pandas dtype {frame[name].dtype}, expected {want}")
    for part in parts:
        found = (pq.read_metadata(part).metadata or {}).get(b"formation.run_id", b"").decode()
        if found != run_id:
            fail(f"{part}: formation.run_id {found} != {run_id}")
    for vehicle in (1, 2, 3):
        t_s = frame[frame.vehicle == vehicle].t_s.to_numpy()
        steps = np.diff(t_s)
        if t_s[0] != 0.0 or not np.allclose(steps, 1e-3, rtol=0, atol=1e-9):
            fail(f"vehicle {vehicle}: times from {t_s[0]} with steps {steps.min()} to {steps.max()} s")
    print(f"parts {len(parts)}, rows {len(frame)}, t = {frame.t_s.min()} to {frame.t_s.max()} s")
    print("trace_parquet: ok")
    return 0


def main() -> int:
    if sys.argv[1] == "--parts":
        return check_parts(sys.argv[2], int(sys.argv[3]), sys.argv[4])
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
