"""``sandswim calibrate``'s outputs: the fit files (``fit.json``, ``drag.json``), the medium
preset (``dem-calibrated.yaml``) and the plots (``impact_fit.png``, ``drag_fit.png``)."""
from __future__ import annotations

import json
from pathlib import Path

SEED_BROADSIDE_N = 3.2       # N: the seed's drag of one motor-sized block, 4 cm deep, 0.25 m/s


# --------------------------------------------------------------------------------------------
# Impact test
# --------------------------------------------------------------------------------------------
def write_impact_fit(out: Path, fit, dem_law: str, preset_name: str, measured: str,
                     speed: float) -> None:
    """``out/fit.json`` and ``out/dem-calibrated.yaml``: the DEM preset ``preset_name`` with the
    fitted k and G_n (``fit``: :func:`sim_node.dem.calibrate.fit_impact`'s result)."""
    import yaml

    (out / "fit.json").write_text(json.dumps({**fit.__dict__, "dem_law": dem_law}, indent=2))
    preset = {k: v for k, v in yaml.safe_load(
        (Path(__file__).resolve().parents[2] / "sandswim_core" / "presets" / f"{preset_name}.yaml"
         ).read_text()).items()}
    preset.update(name="dem-calibrated", k=float(fit.k), G_n=float(fit.G_n),
                  source=f"sandswim calibrate impact --measured {measured} --speed {speed:g}: "
                         f"rms error {fit.rms_error:.3g} m/s^2 after {fit.evaluations} DEM impacts")
    (out / "dem-calibrated.yaml").write_text(yaml.safe_dump(preset, sort_keys=False))


def plot_impact(path: Path, t_meas, a_meas, t_sim, a_sim, fit, speed: float) -> None:
    """The measured and the fitted DEM ball acceleration against time from contact."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(t_meas * 1e3, a_meas, "k.", ms=3, label="measured")
    ax.plot(t_sim * 1e3, a_sim, "r-", label=f"DEM k={fit.k:.3g}, G_n={fit.G_n:.3g}")
    ax.set_xlabel("time from contact (ms)")
    ax.set_ylabel("ball acceleration (m/s$^2$)")
    ax.set_title(f"impact at {speed:g} m/s")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


# --------------------------------------------------------------------------------------------
# Drag test
# --------------------------------------------------------------------------------------------
def write_drag(out: Path, points, fit: dict, alone, broadside_n: float, eta: float,
               ratio: float, dem_params: dict, law_name: str, law: dict, *, speed: float,
               depth: float, guard: float, angles) -> None:
    """``out/drag.json``, ``out/dem-calibrated.yaml`` (the RFT preset of the fit) and
    ``out/drag_fit.png``."""
    (out / "drag.json").write_text(json.dumps(
        {"points": [pt.__dict__ for pt in points], "fit": fit, "speed": speed,
         "depth": depth, "guard": guard, "alone_broadside": alone.__dict__,
         "alone_broadside_force_n": broadside_n, "seed_broadside_force_n": SEED_BROADSIDE_N,
         "rft_swim_eta": eta, "lengthwise_to_broadside": ratio, "dem_params": dem_params,
         "dem_law": law_name, "dem_law_params": law},
        indent=2))
    write_drag_preset(out / "dem-calibrated.yaml", fit, speed=speed, depth=depth, guard=guard,
                      angles=angles)
    plot_drag(out / "drag_fit.png", points, fit)


def write_drag_preset(path: Path, fit: dict, *, speed: float, depth: float, guard: float,
                      angles) -> None:
    import yaml

    from sim_node.dem.drag import rft_preset

    preset = rft_preset(fit, depth, f"sandswim calibrate drag: DEM block drag at "
                                    f"{speed:g} m/s, guards {guard:g} m, "
                                    f"angles {angles}, rms {fit['rms']:.3g} N/m")
    path.write_text(yaml.safe_dump(preset, sort_keys=False))


def plot_drag(path: Path, points, fit: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from sim_node.dem.drag import rft_forces

    psi = np.linspace(0, np.pi / 2, 50)
    fp, fl = rft_forces(psi, fit["C_S"], fit["C_F"], fit["C_L"], fit["cot_gamma0"])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([pt.psi_deg for pt in points], [pt.f_perp for pt in points], "bo", label="DEM F_perp")
    ax.plot([pt.psi_deg for pt in points], [pt.f_par for pt in points], "rs", label="DEM F_par")
    ax.plot(np.degrees(psi), fp, "b-", label="RFT fit F_perp")
    ax.plot(np.degrees(psi), fl, "r-", label="RFT fit F_par")
    ax.set_xlabel("psi (deg)")
    ax.set_ylabel("force per unit length (N/m)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
