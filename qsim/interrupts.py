"""Ctrl-C and SIGTERM end a command the same way: stop, write what is done, exit 130 (SIGINT) or 143 (SIGTERM).

:func:`install` (called by ``qsim``'s ``main``) makes SIGTERM raise :class:`Terminated`, a
``KeyboardInterrupt``, so every path that handles Ctrl-C (the loop's "interrupted" verdict, the recorder's
footer, the campaign writing its finished rows) handles ``kill`` too. A second SIGTERM while that clean-up
runs is ignored (SIGKILL still ends the process). :func:`exit_code` is the code for the signal received.
"""

from __future__ import annotations

import signal
import threading

__all__ = ["Terminated", "install", "exit_code", "received"]

_received: list[int] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C."""


def _on_term(signum, frame):
    if _received:  # already stopping: let the clean-up finish
        return
    _received.append(signum)
    raise Terminated


def install() -> None:
    """SIGTERM → :class:`Terminated` (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_term)


def received() -> int | None:
    """The signal that stopped the command (SIGTERM), None for Ctrl-C or none."""
    return _received[0] if _received else None


def exit_code() -> int:
    """143 after SIGTERM, else 130 (Ctrl-C)."""
    return 128 + signal.SIGTERM if received() == signal.SIGTERM else 130
