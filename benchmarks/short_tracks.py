"""Benchmark: `starnet sample` on a recording of many one-frame tracks (a hostile input).

Memory must grow with the rows that can make a window, not with tracks x recording length: a
5.8 MB CSV of 100,000 one-frame tracks spread over a 10-minute recording, plus one car that
drives through all of it, is staged and sampled, and the peak memory of `sample` (the whole
process tree) and its wall time are printed beside those of a recording of the same length
without the short tracks.

    python benchmarks/short_tracks.py [--tracks 100000] [--minutes 10]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._measure import measure
from tests.fakes import FAKE_MAP, HEADER

REPO = Path(__file__).resolve().parents[1]


def write_release(root: Path, short_tracks: int, minutes: float) -> Path:
    """An INTERACTION-layout folder: one recording with one car driving along the fake road for
    the whole recording and ``short_tracks`` one-frame cars, one at every frame in turn."""
    (root / "maps").mkdir(parents=True)
    (root / "maps" / "DR_TEST_Road.osm").write_text(FAKE_MAP)
    tdir = root / "recorded_trackfiles" / "DR_TEST_Road"
    tdir.mkdir(parents=True)
    frames = int(minutes * 600)
    rows = [HEADER]
    rows += [f"1,{f},{100 * f},car,{0.2 * (f % 1000):.3f},1.750,2.000,0.000,0.000,4.500,1.800"
             for f in range(1, frames + 1)]
    rows += [f"{t + 2},{t % frames + 1},{100 * (t % frames + 1)},car,{5.0 + t % 150:.3f},5.250,8.000,0.000,0.000,"
             "4.500,1.800" for t in range(short_tracks)]
    (tdir / "vehicle_tracks_000.csv").write_text("\n".join(rows) + "\n")
    return root


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", type=int, default=100_000, help="one-frame tracks in the recording")
    ap.add_argument("--minutes", type=float, default=10.0, help="the recording's length")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    cli = [sys.executable, str(REPO / "cli.py")]
    with tempfile.TemporaryDirectory() as tmp:
        for label, short in (("one long track", 0), (f"and {args.tracks:,} one-frame tracks", args.tracks)):
            raw = write_release(Path(tmp) / f"raw{short}", short, args.minutes)
            staged = Path(tmp) / f"staged{short}"
            size = (raw / "recorded_trackfiles" / "DR_TEST_Road" / "vehicle_tracks_000.csv").stat().st_size
            assert measure([*cli, "prepare", "interaction", "--raw", str(raw), "--out", str(staged)]).returncode == 0
            m = measure([*cli, "sample", "--data", str(staged), "--joint", "--workers", "1"])
            print(f"{label:>32}: CSV {size / 1e6:5.1f} MB, sample peak {m.peak_rss_bytes / 2**20:6.0f} MB, "
                  f"{m.wall_s:5.1f} s wall (rc {m.returncode})")


if __name__ == "__main__":
    main()
