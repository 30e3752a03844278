"""The one progress display: a tqdm bar on stderr, or nothing when disabled.

Used by the loop's progress sink (``bbw-mj run``), the sweep runner (cases)
and the optimizer (generations).
"""

from __future__ import annotations


class ProgressBar:
    """``total`` units of work; :meth:`advance` by ``n`` with an optional status text."""

    def __init__(self, total: float, *, unit: str, desc: str, initial: float = 0,
                 enabled: bool = True, bar_format: str | None = None):
        self.bar = None
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=initial, unit=unit, desc=desc,
                            bar_format=bar_format)

    def advance(self, n: float = 1, status: str | None = None) -> None:
        if self.bar is not None:
            if n:
                self.bar.update(n)
            if status is not None:
                self.bar.set_postfix_str(status, refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
