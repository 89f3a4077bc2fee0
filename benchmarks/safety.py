"""Collision-free on every map, for several seeds: overlaps, off-road states and the
least walker-vehicle distance of simulated traffic, per map and seed.

Each generated map and each real inD map given is simulated for ``--minutes`` at default demand
with seeds 0..N-1 (the simulator's own 10 Hz states, no tracker noise), and measured by
pipeline.simulate.realism. Prints a Markdown table, a row per map, the figures of each seed.

    python benchmarks/safety.py --ind-maps ../shared/data/inD-maps/lanelets --seeds 5 --minutes 10
    python benchmarks/safety.py --ind-maps ../shared/data/inD-maps/lanelets --demand 3 --only roundabout bendplatz
    python benchmarks/safety.py --variants 8 --seeds 2 --minutes 3

``--variants N`` adds N shapes of each generated map (pipeline.simulate.mapgen.variant: radii,
ring lanes, arm counts and entry angles drawn from the variant's number), maps the simulator was
never tuned on.

``--demand`` multiplies each map's default arrivals (stress: queues, cycles of waits); the
gridlock column is the longest stretch in which every vehicle on the map stands.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.simulate.mapgen import GENERATED, variant  # noqa: E402
from pipeline.simulate.realism import measure  # noqa: E402
from pipeline.simulate.simulator import default_config, place_map, simulate_logs  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ind-maps", type=Path, default=None, help="real inD maps folder (01_bendplatz/...)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per map")
    ap.add_argument("--minutes", type=float, default=10.0, help="simulated minutes per seed")
    ap.add_argument("--demand", type=float, default=1.0, help="multiple of each map's default arrivals per minute")
    ap.add_argument("--only", nargs="*", default=[], help="maps whose name contains one of these (default: all)")
    ap.add_argument("--variants", type=int, default=0, help="also N variants of each generated map")
    args = ap.parse_args()
    specs = sorted(GENERATED)
    if args.ind_maps is not None:
        specs += [str(p) for p in sorted(args.ind_maps.glob("*/location*.osm"))]
    specs = [s for s in specs if not args.only or any(o in s for o in args.only)]
    variants = tempfile.TemporaryDirectory()
    for kind in sorted(GENERATED):
        for v in range(args.variants):
            osm = Path(variants.name) / f"{kind}-variant-{v}" / "location9.osm"
            variant(kind, v).write(osm)
            specs.append(str(osm))
    print(f"{args.minutes:g} simulated minutes per seed, seeds 0..{args.seeds - 1}, {args.demand:g}x default demand\n")
    print("| map | vehicles | overlapping pairs | states off the drivable lanelets | least walker gap (m) "
          "| longest gridlock (s) | CPU s |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for spec in specs:
            lmap = place_map(spec, Path(tmp) / Path(spec).stem).load()
            rows = []
            for seed in range(args.seeds):
                t = time.process_time()
                cfg = default_config(Path(spec).parent.name.split('-variant-')[0] if '-variant-' in spec else spec)
                cfg = replace(cfg, arrivals_per_minute=cfg.arrivals_per_minute * args.demand)
                logs, _ = simulate_logs(lmap, args.minutes, cfg, seed, warn=lambda m: None)
                rows.append((measure(logs, lmap), time.process_time() - t))
            gaps = [f"{r.min_walker_gap:.2f}" for r, _ in rows if r.min_walker_gap < float("inf")]
            print(f"| {Path(spec).parent.name if spec.endswith('.osm') else spec} "
                  f"| {' / '.join(str(r.vehicles) for r, _ in rows)} "
                  f"| {' / '.join(str(r.overlapping_pairs) for r, _ in rows)} "
                  f"| {' / '.join(f'{1 - r.inside_drivable:.4f}' for r, _ in rows)} "
                  f"| {' / '.join(gaps) or 'no walkers'} "
                  f"| {' / '.join(f'{r.longest_gridlock_s:.0f}' for r, _ in rows)} "
                  f"| {sum(c for _, c in rows) / len(rows):.0f} |", flush=True)


if __name__ == "__main__":
    main()
