"""Write the golden trajectory of CONTRACT §9's default contact law (history, no rolling).

Run with the engine *before* the contact-law variants existed (commit 4fce6b3) to make
``tests/data/dem_default_law_golden.npz``; ``test_contact_laws.py`` checks that today's
engine, with the variants off, still gives these numbers::

    git archive 4fce6b3 sim_node sandswim_core | tar -x -C /tmp/dem_old
    PYTHONPATH=/tmp/dem_old .venv/bin/python tests/dem/make_default_law_golden.py OUT.npz
"""
from __future__ import annotations

import sys

import numpy as np


def golden_run():
    """A 600-sphere bed falling and packing (2 chunks with halos, walls), then a box
    ploughing through it: positions, velocities and spins after each phase."""
    from sim_node.dem import Body, DemSystem, standard_bed

    x, r, p = standard_bed(600, layers=6, seed=3)
    s = DemSystem(x, r, p, threads=1, chunks=2)
    s.run(2500)
    top = s.surface_height(0.9)
    lx, ly = p.container
    s.set_bodies([Body("box", (0.05, 0.02, 0.03), centre=(lx / 3, ly / 2, top - 0.005),
                       velocity=(0.2, 0.0, -0.02), omega=(0.0, 0.0, 0.5))])
    a = {"x1": s.x[np.argsort(s.ids)].copy(), "v1": s.v[np.argsort(s.ids)].copy()}
    s.run(1500)
    o = np.argsort(s.ids)
    a.update(x2=s.x[o], v2=s.v[o], w2=s.w[o], bforce=s.bforce_sum.copy())
    return a


if __name__ == "__main__":
    np.savez_compressed(sys.argv[1], **golden_run())
