"""MuJoCo's warning messages, routed to the run instead of ``MUJOCO_LOG.TXT``.

Without a user handler MuJoCo's ``mju_warning`` appends each message to
``MUJOCO_LOG.TXT`` in the working directory and prints it.  Importing this module
installs one process-wide handler (``mujoco.set_mju_user_warning``) that writes
no file: inside :func:`collected_warnings` the messages of the calling thread are
collected for the run (the loop turns them into log events, the run into
``summary.json`` entries); elsewhere they go to the ``bbw_mj.mujoco`` logger.
MuJoCo reports a warning of an ``mjData`` once, when its counter
``data.warning[i].number`` first becomes nonzero; the counters hold the counts.
"""

from __future__ import annotations

import contextlib
import logging
import threading

import mujoco

_LOG = logging.getLogger("bbw_mj.mujoco")
_LOCAL = threading.local()


def _handler(message: str) -> None:
    stack = getattr(_LOCAL, "stack", None)
    if stack:
        stack[-1].append(str(message))
    else:
        _LOG.warning("MuJoCo: %s", message)


def install() -> None:
    """Make :func:`_handler` MuJoCo's warning handler (idempotent)."""
    if mujoco.get_mju_user_warning() is not _handler:
        mujoco.set_mju_user_warning(_handler)


@contextlib.contextmanager
def collected_warnings(messages: list | None = None):
    """A list (``messages``, or a new one) that receives the MuJoCo warning messages
    this thread raises in the block."""
    install()
    stack = _LOCAL.__dict__.setdefault("stack", [])
    messages = [] if messages is None else messages
    stack.append(messages)
    try:
        yield messages
    finally:
        del stack[next(i for i in reversed(range(len(stack))) if stack[i] is messages)]


def warning_counts(data) -> dict[str, int]:
    """{warning name: count} of ``data``'s nonzero MuJoCo warning counters."""
    return {mujoco.mjtWarning(i).name: int(w.number)
            for i, w in enumerate(data.warning) if w.number}


install()
