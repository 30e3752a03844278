"""Exceptions of bbw-mj: every one names what was wrong and where."""

from __future__ import annotations

from pathlib import Path


class BbwError(Exception):
    """Base class of every error bbw-mj raises on purpose."""


class ParameterError(BbwError, ValueError):
    """A parameter set (file or object) is invalid.

    Carries the file (when known), the field path, the offending value and the
    allowed range, so a message can always say where to look.
    """

    def __init__(self, field: str, value: object, allowed: str,
                 reason: str | None = None, file: str | Path | None = None):
        self.field = field
        self.value = value
        self.allowed = allowed
        self.reason = reason
        self.file = None if file is None else str(file)
        super().__init__(self._message())

    def _message(self) -> str:
        where = f"{self.file}: " if self.file else ""
        why = f": {self.reason}" if self.reason else ""
        return (f"{where}field '{self.field}' = {self.value!r}{why} "
                f"(allowed: {self.allowed})")

    def with_context(self, file: str | Path | None = None,
                     prefix: str | None = None) -> "ParameterError":
        """Return a copy that also names the file and/or the enclosing table."""
        field = f"{prefix}.{self.field}" if prefix else self.field
        return ParameterError(field, self.value, self.allowed, self.reason,
                              file if file is not None else self.file)


class SimulationDiverged(BbwError, RuntimeError):
    """The simulated state became non-finite or non-physical."""

    def __init__(self, time_s: float, what: str, state: dict[str, float]):
        self.time_s = time_s
        self.what = what
        self.state = dict(state)
        shown = ", ".join(f"{k}={v:.6g}" for k, v in self.state.items())
        super().__init__(f"simulation diverged at t = {time_s:.6f} s: {what} [{shown}]")
