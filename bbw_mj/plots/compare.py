"""Figures of a testbed comparison: pedal ratio over travel, tracking, pressures, linkages."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.kinematics import LeverKinematics


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------
def _colors(n):
    from matplotlib import colormaps
    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def plot_pedal_ratio(labels, testbeds, path) -> Path:
    """Pedal ratio r2/|J| against pad travel (mm), one curve per testbed."""
    from bbw_mj.plots.figure import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for lab, tb, c in zip(labels, testbeds, _colors(len(labels))):
        kin = LeverKinematics.from_testbed(tb)
        phi = np.linspace(0.0, tb.geometry.phi_max, 301)
        ax.plot(tb.geometry.r2 * phi * 1e3, kin.pedal_ratio(phi), color=c, lw=1.5, label=lab)
    ax.set_xlabel("pad travel s [mm]")
    ax.set_ylabel("pedal ratio r2/|J| [1]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Pedal ratio over the travel", fontsize=10)
    return save_figure(fig, path)


def plot_tracking(runs: list, path, scenario: str) -> Path:
    """Tracking error s_kd − s_k (upper) and valve command (lower), overlaid."""
    from bbw_mj.plots.figure import pyplot, save_figure
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.2), dpi=120, sharex=True)
    for r, c in zip(runs, _colors(len(runs))):
        if r.status != "ok":
            a1.plot([], [], color=c, label=f"{r.label} ({r.status})")
            continue
        ch = r.channels
        a1.plot(ch["time"], ch["tracking_error"] * 1e3, color=c, lw=1.0, label=r.label)
        a2.plot(ch["time"], ch["valve_command"], color=c, lw=0.9)
    a1.set_ylabel("tracking error [mm]")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.set_ylabel("valve command U [1]")
    a2.set_xlabel("time [s]")
    a2.grid(alpha=0.3)
    a1.set_title(f"Tracking error and valve — {scenario}", fontsize=10)
    return save_figure(fig, path)


def plot_pressures(runs: list, path, scenario: str) -> Path:
    """Chamber pressures p1 (solid) and p2 (dashed), overlaid."""
    from bbw_mj.plots.figure import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for r, c in zip(runs, _colors(len(runs))):
        if r.status != "ok":
            ax.plot([], [], color=c, label=f"{r.label} ({r.status})")
            continue
        ch = r.channels
        ax.plot(ch["time"], ch["p1"] / 1e5, color=c, lw=1.1, label=f"{r.label} p1")
        ax.plot(ch["time"], ch["p2"] / 1e5, color=c, lw=1.0, ls="--", label=f"{r.label} p2")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("pressure [bar]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"Chamber pressures — {scenario}", fontsize=10)
    return save_figure(fig, path)


def linkage_outline(testbed: Testbed, phi: float) -> dict[str, np.ndarray]:
    """Points and polygons (x, z in m) of the linkage drawn at pedal angle φ (rad).

    The barrel runs from the mount C towards the rod eye over the closed length
    B = l_c0 − s_k0 (eye-to-eye with the rod fully in); the piston sits
    B − L + s_k from C and the rod, of length L, joins it to the eye E.
    """
    kin = LeverKinematics.from_testbed(testbed)
    c = testbed.cylinder
    O = np.zeros(2)
    E = kin.rod_eye(phi)
    P = kin.pad(phi)
    C = kin.mount
    d = float(np.linalg.norm(E - C))
    u = (E - C) / d
    n = np.array([-u[1], u[0]])
    B = kin.closed_length
    s_k = d - B
    wall = 0.15 * c.bore
    half = 0.5 * c.bore + wall

    def rect(start, length, half_width):
        a, b = start, start + length * u
        return np.array([a + half_width * n, b + half_width * n, b - half_width * n,
                         a - half_width * n, a + half_width * n])

    piston_at = C + (B - c.stroke + s_k) * u
    return {"O": O, "E": E, "pad": P, "C": C, "lever": np.array([O, P]),
            "barrel": rect(C, B, half), "bore": rect(C + wall * u, B - wall, 0.5 * c.bore),
            "piston": rect(piston_at - 0.004 * u, 0.008, 0.5 * c.bore),
            "rod": rect(piston_at, c.stroke, 0.5 * c.rod), "s_k": np.array([s_k])}


def plot_linkages(labels, testbeds, path) -> Path:
    """To-scale schematic of each linkage at rest (solid) and at full travel (faded).

    All panels share one scale (mm, equal aspect): sizes compare directly.
    """
    from bbw_mj.plots.figure import pyplot, save_figure
    plt = pyplot()
    n = len(testbeds)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    outlines = [(linkage_outline(tb, 0.0), linkage_outline(tb, tb.geometry.phi_max))
                for tb in testbeds]
    pts = np.concatenate([np.concatenate([o["barrel"], o["lever"], o["rod"]])
                          for pair in outlines for o in pair]) * 1e3
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.08 * (hi - lo).max()
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.6 * nrow), dpi=120,
                             squeeze=False)
    for ax, lab, tb, (rest, full) in zip(axes.flat, labels, testbeds, outlines):
        for o, alpha, ls in ((full, 0.35, "--"), (rest, 1.0, "-")):
            k = 1e3
            ax.fill(*(o["barrel"] * k).T, color="0.75", alpha=alpha, lw=0)
            ax.fill(*(o["bore"] * k).T, color="#f3e6b3", alpha=alpha, lw=0)
            ax.fill(*(o["rod"] * k).T, color="0.35", alpha=alpha, lw=0)
            ax.fill(*(o["piston"] * k).T, color="0.15", alpha=alpha, lw=0)
            ax.plot(*(o["lever"] * k).T, color="tab:blue", lw=3.0, alpha=alpha, ls=ls,
                    solid_capstyle="round")
            ax.plot(*(o["E"] * k), "o", color="tab:red", ms=5, alpha=alpha)
            ax.plot(*(o["pad"] * k), "s", color="tab:blue", ms=7, alpha=alpha)
        ax.plot(0, 0, "^", color="k", ms=9)
        ax.plot(*(rest["C"] * 1e3), "^", color="k", ms=9)
        g = tb.geometry
        arc = np.linspace(0.0, g.phi_max, 40)
        ax.plot(g.r2 * np.sin(arc) * 1e3, -g.r2 * np.cos(arc) * 1e3, ":", color="tab:blue",
                lw=0.8)
        ax.annotate("O", (0, 0), textcoords="offset points", xytext=(-10, 4), fontsize=8)
        ax.annotate("C", tuple(rest["C"] * 1e3), textcoords="offset points", xytext=(4, -12),
                    fontsize=8)
        ax.annotate("E", tuple(rest["E"] * 1e3), textcoords="offset points", xytext=(-12, -4),
                    fontsize=8, color="tab:red")
        warn = ""
        kin = LeverKinematics.from_testbed(tb)
        if kin.closed_length <= tb.cylinder.stroke:
            warn = "\n(closed length ≤ stroke: no real cylinder fits)"
        ax.set_title(f"{lab}: r1 {g.r1 * 1e3:.0f}, r2 {g.r2 * 1e3:.0f} mm, "
                     f"α {math.degrees(g.alpha):.1f}°, bore {tb.cylinder.bore * 1e3:.0f} mm"
                     f"{warn}", fontsize=8)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.grid(alpha=0.25)
        ax.set_xlabel("x [mm] (forward)")
        ax.set_ylabel("z [mm] (up)")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Linkages to scale: at rest (solid) and at full travel (faded)", fontsize=10)
    return save_figure(fig, path)
