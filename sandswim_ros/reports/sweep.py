"""``sandswim sweep``'s outputs: the table (``sweep.csv``, ``sweep.json``) and the plot
(``sweep.png``: eta, speed and peak torque against the swept parameter)."""
from __future__ import annotations

import json
from pathlib import Path


def write_outputs(rows: list[dict], xlabel: str, out: Path) -> None:
    """Write ``out/sweep.csv``, ``out/sweep.json`` and ``out/sweep.png`` (x axis: ``xlabel``)."""
    import csv

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(rows[0])
    with open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    (out / "sweep.json").write_text(json.dumps(rows, indent=2))
    x = [r["value"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    for ax, key, label in zip(axes, ("eta", "speed", "torque_peak"),
                              ("wave efficiency eta", "speed (m/s)", "peak motor torque (N m)")):
        ax.plot(x, [r[key] for r in rows], "o-")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=110)
    plt.close(fig)
