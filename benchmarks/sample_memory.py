"""Benchmark: peak memory of `starnet sample --joint` as the dataset grows.

The shared INTERACTION recordings are staged once, once again as three copies of themselves
(each scenario under three names, its map and CSVs linked, not copied), and sampled with
`--joint`; the peak memory of the whole process tree and the wall time are printed per dataset
size. Memory must stay that of a few recordings (the tensor stores are written front to back),
while time grows with the samples.

    python benchmarks/sample_memory.py [--raw ../shared/data/INTERACTION-Dataset-DR-v1_1] [--copies 1 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._measure import SHARED_INTERACTION, measure

REPO = Path(__file__).resolve().parents[1]


def copies_of(raw: Path, out: Path, copies: int) -> Path:
    """An INTERACTION release holding every scenario of ``raw`` ``copies`` times (symbolic links)."""
    (out / "maps").mkdir(parents=True)
    tracks = out / "recorded_trackfiles"
    tracks.mkdir()
    for listing in (raw / "recorded_trackfiles").glob("validation*.txt"):  # the copies all train
        (tracks / listing.name).symlink_to(listing.resolve())
    for scenario in sorted(p for p in (raw / "recorded_trackfiles").iterdir() if p.is_dir()):
        for c in range(copies):
            name = scenario.name if c == 0 else f"{scenario.name}_copy{c}"
            (out / "maps" / f"{name}.osm").symlink_to((raw / "maps" / f"{scenario.name}.osm").resolve())
            (tracks / name).mkdir()
            for csv in sorted(scenario.glob("*.csv")):
                (tracks / name / csv.name).symlink_to(csv.resolve())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--raw", type=Path, default=SHARED_INTERACTION)
    ap.add_argument("--copies", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if not args.raw.is_dir():
        sys.exit(f"{args.raw}: not found (the shared INTERACTION data is needed for this benchmark)")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    cli = [sys.executable, str(REPO / "cli.py")]
    for copies in args.copies:
        with tempfile.TemporaryDirectory() as tmp:
            raw = copies_of(args.raw, Path(tmp) / "raw", copies)
            staged = Path(tmp) / "staged"
            assert measure([*cli, "prepare", "interaction", "--raw", str(raw), "--out", str(staged)]).returncode == 0
            m = measure([*cli, "sample", "--data", str(staged), "--joint", "--workers", str(args.workers)])
            samples = sum(json.loads(p.read_text())["count"] for p in (staged / "store").glob("*/meta.json"))
            print(f"{copies}x the shared data ({samples:,} samples): sample --joint peak "
                  f"{m.peak_rss_bytes / 2**30:.2f} GB, {m.wall_s:.0f} s wall, {m.cpu_s:.0f} CPU-s (rc {m.returncode})")


if __name__ == "__main__":
    main()
