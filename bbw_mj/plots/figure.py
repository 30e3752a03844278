"""The figure helpers every plot uses: headless pyplot, titles, saving (and closing)."""

from __future__ import annotations

from pathlib import Path


def pyplot():
    """matplotlib.pyplot on the Agg backend (headless; imported on first use)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def set_title(ax, title):
    """A small title, or none for an empty one."""
    if title:
        ax.set_title(title, fontsize=10)


def save_figure(fig, path) -> Path:
    """Lay out, write ``path`` (folders created) and close ``fig``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path
