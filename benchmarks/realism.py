"""Simulated traffic against real traffic: the figures of pipeline.views.traffic_stats, side by side.

Every staged data folder given is measured over the sampler's own windows, per map type
(intersection, roundabout, merge); ``--simulate`` first simulates, stages and measures each
generated map and each real inD map given (``--ind-maps``), one recording of ``--sim-minutes``
each, with ``--seed``, and counts the overlaps and off-road states of the same traffic. Prints a
Markdown table (a column per data folder and map type).

    # the real INTERACTION recordings (staged) against fresh simulated traffic on every map:
    python benchmarks/realism.py --data interaction=STAGED --simulate --ind-maps ../shared/data/inD-maps/lanelets
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.simulate.mapgen import GENERATED  # noqa: E402
from pipeline.simulate.realism import Realism, measure  # noqa: E402
from pipeline.simulate.simulator import simulate  # noqa: E402
from pipeline.views.traffic_stats import MAP_TYPES, TrafficStats, data_figures, summarize  # noqa: E402

ROWS = [  # (label, how to read it from TrafficStats)
    ("targets", lambda s: f"{s.targets:,}"),
    ("cv ADE / FDE (m)", lambda s: f"{s.cv_ade:.3f} / {s.cv_fde:.3f}"),
    ("near-stationary share", lambda s: f"{s.stationary_share:.3f}"),
    ("with a leader", lambda s: f"{s.with_leader_share:.3f}"),
]
DISTRIBUTIONS = [("speed (m/s)", "speed"), ("|lon. acc.| (m/s^2)", "lon_acc"), ("|lat. acc.| (m/s^2)", "lat_acc"),
                 ("|jerk| (m/s^3)", "jerk"), ("|heading change| 3 s (rad)", "heading_change"),
                 ("time gap (s)", "time_gap")]


def simulate_all(root: Path, ind_maps: Path | None, minutes: float,
                 seed: int) -> list[tuple[str, Path, Realism]]:
    """Each map simulated into its own inD release, staged: (label, staged folder, the safety
    figures of the same traffic from the simulator's own states) per map."""
    specs = [(name, name) for name in GENERATED]
    if ind_maps is not None:
        specs += [(osm.parent.name, str(osm)) for osm in sorted(ind_maps.glob("*/location*.osm"))]
    out = []
    for i, (label, spec) in enumerate(specs):
        raw, staged = root / f"{label}-raw", root / f"{label}-staged"
        safety: list[Realism] = []
        # What `starnet simulate --recordings 1` writes; the traffic is measured as it is simulated.
        simulate(raw, spec, minutes, 1, seed + i, overwrite=True,
                 observe=lambda _, logs, lmap, to=safety: to.append(measure(logs, lmap)))
        subprocess.run([sys.executable, str(REPO / "cli.py"), "prepare", "inD", "--raw", str(raw), "--out",
                        str(staged)], check=True, cwd=REPO, stdout=subprocess.DEVNULL)
        out.append((f"sim {label}", staged, safety[0]))
    return out


SAFETY = [  # (label, how to read it from the simulator's Realism figures; "-" for recorded data)
    ("overlapping vehicle pairs (simulator states)", lambda r: f"{r.overlapping_pairs}"),
    ("vehicle states off the drivable lanelets", lambda r: f"{1 - r.inside_drivable:.4f}"),
    ("least distance from a walker to a vehicle (m)",
     lambda r: f"{r.min_walker_gap:.2f}" if np.isfinite(r.min_walker_gap) else "no walkers"),
]


def table(columns: list[tuple[str, TrafficStats, Realism | None]]) -> str:
    head = "| figure | " + " | ".join(name for name, _, _ in columns) + " |"
    lines = [head, "|---" * (len(columns) + 1) + "|"]
    for label, read in ROWS:
        lines.append(f"| {label} | " + " | ".join(read(s) for _, s, _ in columns) + " |")
    for label, name in DISTRIBUTIONS:
        cells = [" / ".join(f"{v:.2f}" for v in getattr(s, name)) for _, s, _ in columns]
        lines.append(f"| {label}: p50 / p90 / p99 | " + " | ".join(cells) + " |")
    for label, read in SAFETY:
        lines.append(f"| {label} | " + " | ".join("-" if r is None else read(r) for _, _, r in columns) + " |")
    return "\n".join(lines)


#: The goal: every figure within this share of the real one of its map type.
GOAL_SHARE = 0.25


def against_goal(columns: list[tuple[str, TrafficStats, Realism | None]]) -> str:
    """Per simulated column (one with simulator figures), against the first recorded column of
    its map type: constant velocity's FDE, and which medians and 90th percentiles lie within
    GOAL_SHARE of the real ones."""
    real: dict[str, TrafficStats] = {}
    for name, stats, safety in columns:
        if safety is None:
            real.setdefault(name.split(": ")[-1], stats)
    lines = []
    for name, stats, safety in columns:
        ref = real.get(name.split(": ")[-1])
        if safety is None or ref is None:
            continue
        fde = stats.cv_fde / ref.cv_fde - 1
        missed = [f"{label} {q}" for label, field in DISTRIBUTIONS for k, q in enumerate(("p50", "p90"))
                  if abs(getattr(stats, field)[k] - getattr(ref, field)[k]) > GOAL_SHARE * abs(getattr(ref, field)[k])]
        n, share = 2 * len(DISTRIBUTIONS), f"{100 * GOAL_SHARE:.0f} %"
        verdict = "within" if abs(fde) <= GOAL_SHARE else "outside"
        lines.append(f"- {name}: cv FDE {100 * fde:+.0f} % of the real one ({verdict} {share}); medians and 90th "
                     f"percentiles within {share}: {n - len(missed)} of {n}"
                     + (f" (not: {', '.join(missed)})" if missed else ""))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="*", default=[], help="LABEL=STAGED folders to measure (real or simulated)")
    ap.add_argument("--split", default="all", help="all, train, val or test")
    ap.add_argument("--simulate", action="store_true", help="also simulate, stage and measure every generated map")
    ap.add_argument("--ind-maps", type=Path, default=None, help="with --simulate: the real inD maps folder too")
    ap.add_argument("--sim-minutes", type=float, default=10.0, help="simulated minutes per map")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    folders: list[tuple[str, Path, Realism | None]] = [
        (label, Path(path), None) for label, _, path in (d.partition("=") for d in args.data)]
    with tempfile.TemporaryDirectory() as tmp:
        if args.simulate:
            folders += simulate_all(Path(tmp), args.ind_maps, args.sim_minutes, args.seed)
        columns = []
        for label, path, safety in folders:
            stats = summarize(data_figures(path, args.split), MAP_TYPES)
            columns += [(f"{label}: {kind}", s, safety) for kind, s in stats.items()
                        if kind != "all" or len(stats) > 2]
    print(table(columns))
    goal = against_goal(columns)
    if goal:
        print("\n" + goal)


if __name__ == "__main__":
    main()
