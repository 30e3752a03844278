"""How a run ends: the signals that stop it, its status and the process exit code.

:func:`signals_as_interrupts` makes SIGINT, SIGTERM and SIGHUP raise
:class:`Interrupted` (a :class:`KeyboardInterrupt` carrying the signal number), so a
run stopped by ``timeout``, CI or a container stop finishes its log and summary as a
Ctrl-C does (the loop defers all three while a chunk is written:
``bbw_mj.loop.simulate._interrupts_deferred``).  :func:`exit_code`: 0 ok, 128 + the
signal number when interrupted (130 SIGINT, 143 SIGTERM, 129 SIGHUP), 2 diverged/error.
"""

from __future__ import annotations

import contextlib
import signal
import threading

from bbw_mj.loop.simulate import RUN_SIGNALS


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal (``signum``: SIGINT, SIGTERM or SIGHUP)."""

    def __init__(self, signum: int = signal.SIGINT):
        self.signum = int(signum)
        super().__init__(self.name)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


def signal_of(err: BaseException) -> int:
    """The signal number an interrupt carries (SIGINT for a plain KeyboardInterrupt)."""
    return int(getattr(err, "signum", signal.SIGINT))


def exit_code(status: str, signum: int | None = None) -> int:
    """The process exit code of a run that ended with ``status``."""
    if status == "ok":
        return 0
    if status == "interrupted":
        return 128 + int(signum or signal.SIGINT)
    return 2


def _raise(signum, frame):
    raise Interrupted(signum)


@contextlib.contextmanager
def signals_as_interrupts():
    """Inside the block, SIGINT/SIGTERM/SIGHUP raise :class:`Interrupted` (main thread only;
    a signal ignored when the block starts stays ignored)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # an ignored signal stays ignored (``nohup`` ignores SIGHUP, ``cmd &`` SIGINT)
    previous = {s: signal.signal(s, _raise) for s in RUN_SIGNALS
                if signal.getsignal(s) != signal.SIG_IGN}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)


@contextlib.contextmanager
def signals_recorded():
    """Inside the block the three signals are only recorded (yielded list of numbers):
    the last renames and the summary of a finished run are not cut in half."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous = {s: signal.signal(s, lambda n, frame: caught.append(n)) for s in RUN_SIGNALS
                if signal.getsignal(s) != signal.SIG_IGN}
    try:
        yield caught
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
