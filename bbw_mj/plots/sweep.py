"""Figures of a sweep: metric maps over one or two fields, and the ranking of the points."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bbw_mj.plots.units import display_label, display_scale


def _default_map_metrics(definition) -> list[str]:
    first = "peak_piston_error_m" if definition.model == "closed-loop" else "peak_valve_command"
    return ["objective", first, "p1_max_Pa", "saturation_time_s"]


def plot_maps(definition, points: list[dict], path: Path,
              fields: tuple[str, ...] | None = None,
              metrics: list[str] | None = None) -> Path | None:
    """Metric maps over one or two swept fields (the best value over the other fields).

    A full grid of the two fields is drawn as cells, any other sample as
    coloured markers; points where every case failed are black crosses.
    """
    from bbw_mj.plots.figure import pyplot, save_figure
    fields = tuple(fields or definition.map_fields or [f.path for f in definition.fields][:2])
    metrics = list(metrics or definition.map_metrics or _default_map_metrics(definition))
    if not fields:
        return None
    plt = pyplot()
    ncol = min(2, len(metrics))
    nrow = math.ceil(len(metrics) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6.0 * ncol, 4.4 * nrow), dpi=110,
                             squeeze=False)
    fa, fsa = fields[0], display_scale(fields[0])[0]
    for ax, metric in zip(axes.flat, metrics):
        fm = display_scale(metric)[0]
        best: dict[tuple, float] = {}
        failed: set[tuple] = set()
        for p in points:
            key = (p[fa], p[fields[1]]) if len(fields) == 2 else (p[fa],)
            v = p.get(metric)
            good = p["status"] == "ok" and isinstance(v, float) and math.isfinite(v)
            if good:
                best[key] = min(best.get(key, math.inf), v)
            else:
                failed.add(key)
        failed -= set(best)
        if len(fields) == 1:
            xs = sorted(best)
            ax.plot([k[0] * fsa for k in xs], [best[k] * fm for k in xs], "o-", color="tab:blue")
            for k in failed:
                ax.axvline(k[0] * fsa, color="k", lw=0.6, ls=":")
            ax.set_ylabel(display_label(metric))
        else:
            fb, fsb = fields[1], display_scale(fields[1])[0]
            ua = sorted({k[0] for k in best} | {k[0] for k in failed})
            ub = sorted({k[1] for k in best} | {k[1] for k in failed})
            full = len(best) + len(failed) == len(ua) * len(ub) and len(ua) > 1 and len(ub) > 1
            if full and best:
                grid = np.full((len(ub), len(ua)), np.nan)
                for (a, b), v in best.items():
                    grid[ub.index(b), ua.index(a)] = v * fm
                ea, eb = _edges(np.array(ua) * fsa), _edges(np.array(ub) * fsb)
                im = ax.pcolormesh(ea, eb, np.ma.masked_invalid(grid), cmap="viridis",
                                   shading="flat")
            elif best:
                ks = sorted(best)
                im = ax.scatter([k[0] * fsa for k in ks], [k[1] * fsb for k in ks],
                                c=[best[k] * fm for k in ks], cmap="viridis", s=36,
                                edgecolors="k", linewidths=0.3)
            else:
                im = None
            if im is not None:
                fig.colorbar(im, ax=ax, label=display_label(metric))
            if failed:
                ks = sorted(failed)
                ax.scatter([k[0] * fsa for k in ks], [k[1] * fsb for k in ks], marker="x",
                           color="k", s=40, label="invalid / failed")
                ax.legend(fontsize=7, loc="upper right")
            ax.set_ylabel(display_label(fb))
        ax.set_xlabel(display_label(fa))
        ax.set_title(metric, fontsize=9)
        ax.grid(alpha=0.25)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    fig.suptitle(f"Sweep '{definition.name}': metric maps ({definition.model})", fontsize=10)
    return save_figure(fig, path)


def _edges(c: np.ndarray) -> np.ndarray:
    """Cell edges around sorted centres (midpoints; half a step beyond the ends)."""
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def plot_ranking(definition, ranked: list[dict], path: Path,
                 top: int = 20) -> Path:
    """Horizontal bars of the best points' J (their field values as labels)."""
    from bbw_mj.plots.figure import pyplot, save_figure
    plt = pyplot()
    ok = [p for p in ranked if p["status"] == "ok"][:top]
    n_failed = sum(1 for p in ranked if p["status"] != "ok")
    fig, ax = plt.subplots(figsize=(8.5, 0.8 + 0.32 * max(len(ok), 1)), dpi=110)
    labels = []
    for p in ok:
        parts = []
        for f in definition.fields:
            s, unit = display_scale(f.path)
            parts.append(f"{f.path.split('.')[-1]}={p[f.path] * s:.4g}{unit and ' ' + unit}")
        labels.append(f"#{p['point_id']}: " + ", ".join(parts))
    y = np.arange(len(ok))
    ax.barh(y, [p["objective"] for p in ok], color="tab:blue")
    ax.set_yticks(y, labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("objective J (lower is better)")
    ax.set_title(f"Sweep '{definition.name}': best {len(ok)} of {len(ranked)} points"
                 f" ({n_failed} invalid / failed)", fontsize=9)
    ax.grid(alpha=0.25, axis="x")
    return save_figure(fig, path)


def sweep_plots(definition, points: list[dict], ranked: list[dict],
                out: Path) -> dict[str, Path]:
    """maps.png and ranking.png into ``out``."""
    files = {"ranking_plot": plot_ranking(definition, ranked, out / "ranking.png")}
    m = plot_maps(definition, points, out / "maps.png")
    if m is not None:
        files["maps"] = m
    return files
