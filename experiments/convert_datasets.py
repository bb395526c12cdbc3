"""Build the compact real-data copies shipped in jaxslam/data from the full
data sets (default: ../shared/data beside the repository).

- jaxslam/data/mrclam6_slice/: MRCLAM Dataset 6 cut to a 40 s window
  (Robots 1 and 2): the original files' header lines and the data lines
  whose time lies in the window, byte for byte (CRLF kept); Barcodes.dat and
  Landmark_Groundtruth.dat whole.
- jaxslam/data/victoria_park.npz: the whole Victoria Park run (odometry,
  tree detections, GPS) as the raw values, via `write_victoria_park_raw`.

Usage: python experiments/convert_datasets.py [--shared DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from jaxslam.datasets.victoria_park import read_victoria_park_raw, write_victoria_park_raw

ROOT = Path(__file__).resolve().parents[1]
MRCLAM_WINDOW = (1248444630.0, 1248444670.0)
"""Unix seconds: 40 s in which Robot 1 sees landmarks, other robots and an unknown barcode."""
MRCLAM_ROBOTS = (1, 2)


def slice_lines(src: Path, dst: Path, window: tuple[float, float] | None) -> int:
    """Copy `src` to `dst` keeping '#' lines and, with a window, only the data
    lines whose first column (time [s]) lies in it. Returns the data lines kept."""
    kept, out = 0, []
    for line in src.read_bytes().splitlines(keepends=True):
        text = line.strip()
        if not text or text.startswith(b"#"):
            out.append(line)
            continue
        if window is None or window[0] <= float(text.split()[0]) <= window[1]:
            out.append(line)
            kept += 1
    dst.write_bytes(b"".join(out))
    return kept


def convert_mrclam(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat"):
        slice_lines(src / name, dst / name, None)
    for robot in MRCLAM_ROBOTS:
        for kind in ("Odometry", "Measurement", "Groundtruth"):
            name = f"Robot{robot}_{kind}.dat"
            kept = slice_lines(src / name, dst / name, MRCLAM_WINDOW)
            print(f"{dst / name}: {kept} lines, {os.path.getsize(dst / name)} bytes")


def convert_victoria_park(src: Path, dst: Path) -> None:
    raw = read_victoria_park_raw(src)
    write_victoria_park_raw(dst, raw)
    print(f"{dst}: {raw.scan_time.size} scans, {raw.detections.shape[1]} detections, {os.path.getsize(dst)} bytes")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data", help="folder holding mrclam/ and victoria_park/")
    parser.add_argument("--out", type=Path, default=ROOT / "jaxslam" / "data", help="where the copies go")
    args = parser.parse_args(argv)
    convert_mrclam(args.shared / "mrclam" / "dataset6", args.out / "mrclam6_slice")
    convert_victoria_park(args.shared / "victoria_park", args.out / "victoria_park.npz")


if __name__ == "__main__":
    main()
