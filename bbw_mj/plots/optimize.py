"""Figure of a geometry optimization: the objective per generation and the points tried."""

from __future__ import annotations

from pathlib import Path

import numpy as np



def plot_convergence(definition, result,
                     path: Path) -> Path:
    """Best J so far per evaluation (left); the candidates over the first two fields (right)."""
    from bbw_mj.plots.figure import pyplot, save_figure
    from bbw_mj.plots.units import display_label, display_scale
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    pen = definition.objective.penalty
    js = np.array([h["objective"] for h in result.history], dtype=float)
    feasible = js < pen
    best = np.minimum.accumulate(np.where(feasible, js, np.inf))
    a1.plot(np.arange(len(js))[feasible], js[feasible], ".", color="0.6", ms=3,
            label="candidates")
    a1.plot(np.arange(len(js)), np.where(np.isfinite(best), best, np.nan), color="tab:red",
            label="best so far")
    a1.set_xlabel("evaluation")
    a1.set_ylabel("objective J")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    paths = [f.path for f in definition.fields]
    if len(paths) >= 2:
        fa, fb = paths[:2]
        sa, sb = display_scale(fa)[0], display_scale(fb)[0]
        xa = np.array([h[fa] for h in result.history]) * sa
        xb = np.array([h[fb] for h in result.history]) * sb
        sc = a2.scatter(xa[feasible], xb[feasible], c=js[feasible], s=10, cmap="viridis")
        if (~feasible).any():
            a2.scatter(xa[~feasible], xb[~feasible], marker="x", color="k", s=16,
                       label="invalid / failed")
            a2.legend(fontsize=8)
        fig.colorbar(sc, ax=a2, label="J")
        a2.plot(result.values[fa] * sa, result.values[fb] * sb, "*", color="tab:red", ms=14)
        a2.set_xlabel(display_label(fa))
        a2.set_ylabel(display_label(fb))
    else:
        fa = paths[0]
        sa = display_scale(fa)[0]
        xa = np.array([h[fa] for h in result.history]) * sa
        a2.plot(xa[feasible], js[feasible], ".", ms=4)
        a2.axvline(result.values[fa] * sa, color="tab:red")
        a2.set_xlabel(display_label(fa))
        a2.set_ylabel("J")
    a2.grid(alpha=0.3)
    fig.suptitle(f"Optimization '{definition.name}': J = {result.objective:.6g} after "
                 f"{len(js)} candidates", fontsize=10)
    return save_figure(fig, path)
