"""Static force–travel curves of a pedal-feel profile (the paper's Fig. 5 analogue)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bbw_mj.feel.profile import FeelProfile
from bbw_mj.feel.solver import static_curves
from bbw_mj.plots.figure import pyplot, save_figure

__all__ = ["plot_feel_curves"]


def plot_feel_curves(profile: FeelProfile | list[FeelProfile], path: str | Path,
                     measured: Any = None, *, points: int = 600,
                     title: str | None = None) -> Path:
    """Write a PNG of the apply and release thresholds G_a(s), G_r(s) (eq. 1, ṡ → 0±).

    The stick (hysteresis) band between them is shaded; travel in mm, force in N.
    ``profile`` may be a list to compare several.  ``measured``: optional
    (travel_m, force_N) arrays, or an object with ``travel_m`` and ``force_N``
    attributes (e.g. :class:`bbw_mj.feel.fit.MeasuredFeel`), drawn as points.
    Returns the path written.
    """
    plt = pyplot()
    profiles = profile if isinstance(profile, (list, tuple)) else [profile]
    fig, ax = plt.subplots(figsize=(7.0, 4.6), dpi=120)
    if measured is not None:
        if hasattr(measured, "travel_m") and hasattr(measured, "force_N"):
            ms, mf = np.asarray(measured.travel_m), np.asarray(measured.force_N)
        else:
            ms, mf = (np.asarray(a) for a in measured)
        step = max(1, ms.size // 20000)
        ax.plot(ms[::step] * 1e3, mf[::step], ".", ms=1.5, color="0.55", alpha=0.5,
                label="measured", zorder=1)
    colors = ["tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange"]
    for i, p in enumerate(profiles):
        c = colors[i % len(colors)]
        s = np.linspace(0.0, p.s_max, points)
        ga, gr = static_curves(p, s)
        tag = f" ({p.name})" if len(profiles) > 1 else ""
        ax.fill_between(s * 1e3, gr, ga, color=c, alpha=0.15, lw=0,
                        label=f"stick band{tag}", zorder=2)
        ax.plot(s * 1e3, ga, "-", color=c, lw=1.8, label=f"apply  G_a = f_a + F_c,a{tag}",
                zorder=3)
        ax.plot(s * 1e3, gr, "--", color=c, lw=1.8, label=f"release G_r = f_r − F_c,r{tag}",
                zorder=3)
    if len(profiles) == 1:
        p = profiles[0]
        for x in (0.25, 0.75):
            sx = np.array([x * p.s_max])
            ga, gr = static_curves(p, sx)
            ax.annotate(f"hysteresis {float(ga[0] - gr[0]):.0f} N", xy=(sx[0] * 1e3, 0.5 * (ga[0] + gr[0])),
                        xytext=(-80, 18), textcoords="offset points", fontsize=8,
                        arrowprops=dict(arrowstyle="-", color="0.4", lw=0.6))
    ax.set_xlabel("pad travel s [mm]")
    ax.set_ylabel("pad force F_p [N]")
    ax.set_xlim(0.0, max(p.s_max for p in profiles) * 1e3)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    default = ("Static force–travel curves (eq. 1, ṡ → 0±)" if len(profiles) > 1 else
               f"Static force–travel curves (eq. 1, ṡ → 0±): {profiles[0].name}")
    ax.set_title(title or default)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    return save_figure(fig, path)
