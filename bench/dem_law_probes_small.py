#!/usr/bin/env python3
"""Contact-law variants on the drag shape, in the small test bed of tests/dem/test_drag.py.

    NUMBA_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/dem_law_probes_small.py OUT.json

One bed (0.16 x 0.06 m, levelled at 4.5 cm, about 2,000 spheres), the law changed between
rows: a 0.03 x 0.012 x 0.015 m block, top 1 cm deep, 0.25 m/s, 3 cm travel, dragged lengthwise
between 1.5 cm guards and broadside alone (the bed is too narrow for guards across it). Prints
and writes per variant the forces per unit length (N/m) and their ratio; 2-4 min a variant on
a loaded 2-core host. A quick look at the direction each law moves the drag shape; the
default drag bed (bench/dem_drag_shape.py) gives the figures to compare with the seed.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

VARIANTS = {
    "history": {}, "cdt 0.1": dict(rolling="cdt", mu_r=0.1), "cdt 0.3": dict(rolling="cdt", mu_r=0.3),
    "epsd 0.3": dict(rolling="epsd", mu_r=0.3), "sliding": dict(tangential="sliding"),
    "sliding+cdt 0.3": dict(tangential="sliding", rolling="cdt", mu_r=0.3),
    "cdt 0.3, mu_pb 0.6": dict(rolling="cdt", mu_r=0.3, mu_pb=0.6),
}
BLOCK = dict(speed=0.25, depth=0.01, travel=0.03, size=(0.03, 0.012, 0.015))


def main(out: str) -> int:
    from sim_node.dem.drag import drag_test
    from sim_node.dem.robot import level, pour_bed

    bed = pour_bed((0.16, 0.06), 0.05, seed=5)
    bed.run(8000)
    level(bed, 0.045)
    bed.run(1000)
    nominal = bed.params
    print("spheres", bed.n, flush=True)
    rows = {}
    for name, change in VARIANTS.items():
        t0 = time.time()
        bed.params = nominal.replace(**change)
        along = drag_test(bed, 0.0, guard=0.015, **BLOCK)
        broad = drag_test(bed, 90.0, **BLOCK)
        rows[name] = {"law": bed.params.law_name, "law_params": bed.params.law,
                      "f_par_0_guarded": along.f_par, "f_perp_90_alone": broad.f_perp,
                      "ratio": along.f_par / broad.f_perp, "wall_s": time.time() - t0}
        print(name, rows[name], flush=True)
        Path(out).write_text(json.dumps({"spheres": bed.n, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
