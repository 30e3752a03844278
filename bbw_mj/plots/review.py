"""Review plots of a run, from its channels alone (a SimResult or a log read back).

The paper's Fig. 5 (force–travel loop, rendered against designed), Fig. 8
(desired and actual piston position, and the error), Fig. 9 (desired and actual
piston velocity), and the chamber pressures with the valve command.  Headless
(Agg backend); axes in mm, mm/s, N, bar.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from bbw_mj.plots.figure import pyplot, save_figure, set_title


def plot_force_travel(ch: Mapping[str, np.ndarray], profile, path, title: str = "") -> Path:
    """Fig. 5: the rendered loop (measured pad force vs true travel) over the designed curves."""
    from bbw_mj.feel.solver import static_curves
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.6), dpi=120)
    s = np.linspace(0.0, profile.s_max, 400)
    ga, gr = static_curves(profile, s)
    ax.fill_between(s * 1e3, gr, ga, color="tab:blue", alpha=0.12, label="designed stick band")
    ax.plot(s * 1e3, ga, color="tab:blue", lw=1.2, label="designed apply (ṡ → 0⁺)")
    ax.plot(s * 1e3, gr, color="tab:cyan", lw=1.2, label="designed release (ṡ → 0⁻)")
    ax.plot(ch["travel_feel"] * 1e3, ch["pad_force_measured"], color="0.4", lw=0.8, ls="--",
            label="designed response s(t) of eq. (1)")
    ax.plot(ch["pedal_travel"] * 1e3, ch["pad_force_measured"], color="tab:red", lw=1.2,
            label="rendered by the rig")
    ax.set_xlabel("pad travel s [mm]")
    ax.set_ylabel("pad force F_p [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    set_title(ax, title or f"Force–travel loop ({profile.name})")
    return save_figure(fig, path)


def plot_position(ch: Mapping[str, np.ndarray], path, title: str = "") -> Path:
    """Fig. 8: desired and actual piston position (upper), tracking error (lower)."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.2), dpi=120, sharex=True)
    t = ch["time"]
    a1.plot(t, ch["piston_position_ref"] * 1e3, color="tab:blue", lw=1.4, label="desired s_kd")
    a1.plot(t, ch["piston_position"] * 1e3, color="tab:red", lw=1.0, ls="--", label="actual s_k")
    a1.set_ylabel("piston position [mm]")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(t, ch["tracking_error"] * 1e3, color="k", lw=0.9)
    a2.set_ylabel("error s_kd − s_k [mm]")
    a2.set_xlabel("time [s]")
    a2.grid(alpha=0.3)
    set_title(a1, title or "Piston position (Fig. 8)")
    return save_figure(fig, path)


def plot_velocity(ch: Mapping[str, np.ndarray], path, title: str = "") -> Path:
    """Fig. 9: desired and actual piston velocity."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.8), dpi=120)
    t = ch["time"]
    ax.plot(t, ch["piston_velocity_ref"] * 1e3, color="tab:blue", lw=1.4, label="desired ṡ_kd")
    ax.plot(t, ch["piston_velocity"] * 1e3, color="tab:red", lw=1.0, ls="--", label="actual ṡ_k")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("piston velocity [mm/s]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    set_title(ax, title or "Piston velocity (Fig. 9)")
    return save_figure(fig, path)


def plot_pressures(ch: Mapping[str, np.ndarray], path, title: str = "") -> Path:
    """Chamber pressures p1, p2 (upper) and the valve command / opening (lower)."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.2), dpi=120, sharex=True)
    t = ch["time"]
    a1.plot(t, ch["p1"] / 1e5, color="tab:red", lw=1.0, label="p1 (cap side)")
    a1.plot(t, ch["p2"] / 1e5, color="tab:blue", lw=1.0, label="p2 (rod side)")
    a1.set_ylabel("pressure [bar]")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(t, ch["valve_command"], color="k", lw=0.8, label="command U")
    if np.any(ch["valve_opening"] != ch["valve_command"]):
        a2.plot(t, ch["valve_opening"], color="tab:orange", lw=0.8, label="spool opening")
    a2.set_ylabel("valve [−1, 1]")
    a2.set_xlabel("time [s]")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    set_title(a1, title or "Chamber pressures and valve")
    return save_figure(fig, path)


def review_plots(ch: Mapping[str, np.ndarray], profile, folder, prefix: str = "",
                 title: str = "") -> dict[str, Path]:
    """All review plots into ``folder``; returns {name: path}."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    p = f"{prefix}_" if prefix else ""
    sub = f" — {title}" if title else ""
    return {
        "force_travel": plot_force_travel(ch, profile, folder / f"{p}fig5_force_travel.png",
                                          f"Force–travel loop{sub}"),
        "position": plot_position(ch, folder / f"{p}fig8_position.png", f"Piston position{sub}"),
        "velocity": plot_velocity(ch, folder / f"{p}fig9_velocity.png", f"Piston velocity{sub}"),
        "pressures": plot_pressures(ch, folder / f"{p}pressures_valve.png",
                                    f"Pressures and valve{sub}"),
    }
