"""The OSM synthesizer against real HD maps: GT elements per frame, lane width, ped crossings per km.

    PYTHONPATH=. python bench/synth_calibration.py [--frames 200] [--skip-large]

Every map of the data folder (``bench/world_gt.py``'s source list), each measured by
``model.worlds.calibration.world_profile``; a table, then one JSON line ``{"worlds": {name: summary}}``.
"""

from __future__ import annotations

import json
from typing import Any

from bench.world_gt import sources, world_bench_args
from model.worlds.calibration import world_profile
from model.worlds.errors import WorldSourceError
from model.worlds.loader import load_world


def main() -> int:
    got = world_bench_args(__doc__.splitlines()[0], 200)
    if got is None:
        return 2
    args, root = got
    out: dict[str, dict[str, Any]] = {}
    print(
        f"{'world':36s} {'frames':>6s} {'el/frame med':>12s} {'mean':>6s} {'p90':>5s} {'lane w (m)':>10s} {'cross/km':>8s}"
    )
    failed: dict[str, str] = {}
    for name, path, synth in sources(root, args.skip_large):
        try:
            world = load_world(path, synthesize_hd=synth)
        except WorldSourceError as exc:  # reported, not hidden: the JSON line lists it
            failed[name] = str(exc)
            print(f"{name:36s} unreadable: {exc}")
            continue
        s = world_profile(world, args.frames).summary()
        out[name] = s
        print(f"{name:36s} {s['frames']:6d} {s['elements_median']:12.1f} {s['elements_mean']:6.1f} "
              f"{s['elements_p90']:5.1f} {s['lane_width_median_m']:10.2f} {s['crossings_per_km']:8.2f}")  # fmt: skip
    print(json.dumps({"worlds": out, "unreadable": failed}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
