"""Benchmark: prepare, sample, fit and predict throughput of this checkout beside another's.

Each stage runs in both checkouts at once, one process (and one core) each, so that the
machine's swings in speed hit both alike; the figures are wall seconds (prepare, sample,
predict) and fit's own samples/s over one CPU-minute, with the ratio this / other.

    python benchmarks/throughput.py --against /tmp/other-checkout [--raw ../shared/data/INTERACTION-Dataset-DR-v1_1]
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._measure import SHARED_INTERACTION

REPO = Path(__file__).resolve().parents[1]


def _both(commands: dict[str, tuple[Path, list[str]]]) -> dict[str, tuple[float, str]]:
    """Run each (checkout, CLI arguments) at the same time; wall seconds and output of each."""
    env = os.environ | {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    started = {name: (time.perf_counter(), subprocess.Popen([sys.executable, str(repo / "cli.py"), *args], cwd=repo,
                                                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                                            text=True))
               for name, (repo, args) in commands.items()}
    out = {}
    for name, (t0, proc) in started.items():
        text, _ = proc.communicate()
        if proc.returncode != 0:
            sys.exit(f"{name}: {' '.join(commands[name][1])} failed:\n{text[-2000:]}")
        out[name] = (time.perf_counter() - t0, text)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", type=Path, required=True, help="the other checkout (e.g. a git worktree)")
    ap.add_argument("--raw", type=Path, default=SHARED_INTERACTION)
    ap.add_argument("--recording", default="000", help="the recording predict predicts")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"this: {REPO}, other: {args.against}")
    checkouts = {"this": REPO, "other": args.against.resolve()}
    with tempfile.TemporaryDirectory() as tmp:
        root = {name: Path(tmp) / name for name in checkouts}
        rows = []

        def stage(label: str, argv: dict[str, list[str]]) -> dict[str, tuple[float, str]]:
            result = _both({name: (checkouts[name], argv[name]) for name in checkouts})
            rows.append((label, result))
            return result

        stage("prepare interaction (s)", {n: ["prepare", "interaction", "--raw", str(args.raw), "--out",
                                                str(root[n] / "staged"), "--workers", "1"] for n in checkouts})
        stage("sample --joint (s)", {n: ["sample", "--data", str(root[n] / "staged"), "--joint", "--workers", "1"]
                                     for n in checkouts})
        fit = stage("fit starnet, 1 CPU-minute", {n: ["fit", "--data", str(root[n] / "staged"), "--out",
                                                      str(root[n] / "run"), "--cpu-budget", "1", "--threads", "1"]
                                                  for n in checkouts})
        stage("predict one recording (s)", {n: ["predict", str(root[n] / "run"), "--data", str(root[n] / "staged"),
                                                "--out", str(root[n] / "predictions"), "--recording", args.recording,
                                                "--workers", "1"] for n in checkouts})
    print("\n| stage | this | other | this / other |\n|---|---|---|---|")
    for label, result in rows:
        if result is fit:
            rate = {n: float(re.findall(r"([\d.]+) samples/s", text)[-1]) for n, (_, text) in result.items()}
            print(f"| {label} (samples/s) | {rate['this']:.0f} | {rate['other']:.0f} | "
                  f"{rate['this'] / rate['other']:.3f} |")
        else:
            print(f"| {label} | {result['this'][0]:.1f} | {result['other'][0]:.1f} | "
                  f"{result['this'][0] / result['other'][0]:.3f} |")


if __name__ == "__main__":
    main()
