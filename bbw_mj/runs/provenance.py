"""Where a run came from: versions, the source commit, the seed and the command line.

Written into every log as MCAP metadata (strings), so a reviewer can tell what
produced it.
"""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np

from bbw_mj.version import __version__


def git_commit(repo: Path | None = None) -> str:
    """The checkout's commit (with '+dirty' if modified), or '' when unknown."""
    repo = repo or Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if sha and dirty else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def provenance(seed: int | None = None, argv=None) -> dict[str, str]:
    """Versions, commit, seed and command line, as MCAP metadata (strings)."""
    return {"bbw_mj": __version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "git_commit": git_commit(),
            "seed": "" if seed is None else str(seed),
            "command_line": " ".join(sys.argv if argv is None else argv)}
