"""Build the compact real-data copies shipped in jaxslam/data from the full
data sets (default: ../shared/data beside the repository).

- jaxslam/data/mrclam6_slice/: MRCLAM Dataset 6 cut to a 40 s window
  (Robots 1 and 2): the original files' header lines and the data lines
  whose time lies in the window, byte for byte (CRLF kept); Barcodes.dat and
  Landmark_Groundtruth.dat whole.
- jaxslam/data/victoria_park.npz: the whole Victoria Park run (odometry,
  tree detections, GPS) as the raw values, via `write_victoria_park_raw`.
- jaxslam/data/phdslam3.npz: the PHD-SLAM 3.0 synthetic set's landmarks,
  true trajectory and controls from Environment_SLAM.mat, values unchanged.

Usage: python experiments/convert_datasets.py [--shared DIR] [--out DIR]
       [--only {mrclam,victoria_park,phdslam3} ...]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from scipy import io as sio

from jaxslam.datasets.victoria_park import read_victoria_park_raw, write_victoria_park_raw
from jaxslam.files import atomic_write, write_npz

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
    with atomic_write(dst) as f:
        f.write(b"".join(out))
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


def convert_phdslam3(src: Path, dst: Path) -> None:
    """Environment_SLAM.mat -> npz: `landmarks` (160, 2) [m] (rows of
    Landmark_Groundtruth sorted by id), `truth_pose` (4000, 3) from
    Robot_Groundtruth and `controls` (4000, 2) = (speed [m/s], turn rate
    [rad/s]) from Robot_Control, both transposed to one row per step."""
    mat = sio.loadmat(src)
    lms, truth, controls = mat["Landmark_Groundtruth"], mat["Robot_Groundtruth"], mat["Robot_Control"]
    if lms.ndim != 2 or lms.shape[1] != 5 or truth.shape[0] != 3 or controls.shape[0] != 2 or truth.shape[1] != controls.shape[1]:
        raise ValueError(f"{src}: unexpected shapes {lms.shape}, {truth.shape}, {controls.shape}")
    lms = lms[np.argsort(lms[:, 0])]
    write_npz(dst, {"landmarks": lms[:, 1:3].astype(float), "truth_pose": truth.T.astype(float), "controls": controls.T.astype(float)}, compressed=True)
    print(f"{dst}: {lms.shape[0]} landmarks, {truth.shape[1]} steps, {os.path.getsize(dst)} bytes")


CONVERSIONS = ("mrclam", "victoria_park", "phdslam3")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--shared", type=Path, default=ROOT.parent / "shared" / "data", help="folder holding mrclam/, victoria_park/ and phdslam3_synthetic/"
    )
    parser.add_argument("--out", type=Path, default=ROOT / "jaxslam" / "data", help="where the copies go")
    parser.add_argument("--only", nargs="+", choices=CONVERSIONS, default=CONVERSIONS, help="the conversions to run (default: all)")
    args = parser.parse_args(argv)
    if "mrclam" in args.only:
        convert_mrclam(args.shared / "mrclam" / "dataset6", args.out / "mrclam6_slice")
    if "victoria_park" in args.only:
        convert_victoria_park(args.shared / "victoria_park", args.out / "victoria_park.npz")
    if "phdslam3" in args.only:
        convert_phdslam3(args.shared / "phdslam3_synthetic" / "Environment_SLAM.mat", args.out / "phdslam3.npz")


if __name__ == "__main__":
    main()
