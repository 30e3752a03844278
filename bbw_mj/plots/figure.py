"""Review plots of a run, from its channels alone (a SimResult or a log read back).

The paper's Fig. 5 (force–travel loop, rendered against designed), Fig. 8
(desired and actual piston position, and the error), Fig. 9 (desired and actual
piston velocity), and the chamber pressures with the valve command.  Headless
(Agg backend); axes in mm, mm/s, N, bar.
"""

from __future__ import annotations

from pathlib import Path


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _title(ax, title):
    if title:
        ax.set_title(title, fontsize=10)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path
