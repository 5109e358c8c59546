"""The verdict of a user block that fails while flying.

:class:`PluginFailure` is what the loop's blocks raise when a plugin (a controller, an estimator) raises inside
its ``step`` / ``update`` / ``estimate``, or returns what the protocol does not allow (a non-finite command, the
wrong shape or type): the loop ends the run there as **crashed** with :attr:`PluginFailure.reason`, the summary
and the recording are written as after any crash, and :attr:`PluginFailure.cause` keeps the user's exception
so that the command line can show the user's own traceback frames (:func:`user_traceback`).

A plugin that cannot be imported or built fails before anything flies: that is bad input (a one-line
``ValueError``, exit 2), see :func:`where`.
"""

from __future__ import annotations

import os
import traceback

__all__ = ["PluginFailure", "user_traceback", "where", "describe_value"]

_QSIM_DIR = os.path.dirname(os.path.abspath(__file__))


class PluginFailure(Exception):
    """A plugin failed while flying: ``reason`` is the run's crash reason (one line), ``cause`` the plugin's
    own exception when it raised (None when it returned something the protocol does not allow)."""

    def __init__(self, reason: str, cause: BaseException | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.cause = cause


def _is_qsim(filename: str) -> bool:
    return os.path.abspath(filename).startswith(_QSIM_DIR + os.sep)


def user_traceback(exc: BaseException) -> str:
    """The traceback of ``exc`` with qsim's own frames cut (what the user's code did), '' when none is left."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if not _is_qsim(f.filename)]
    if not frames:
        return ""
    text = "".join(traceback.format_list(frames))
    return "Traceback (the plugin's frames; qsim's are left out):\n" + text + "".join(
        traceback.format_exception_only(type(exc), exc))


def where(exc: BaseException) -> str:
    """``file:line`` of the innermost frame outside qsim that raised ``exc`` (a SyntaxError's own place), or ''."""
    if isinstance(exc, SyntaxError) and exc.filename:
        return f"{exc.filename}:{exc.lineno}"
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if not _is_qsim(f.filename)
              and "importlib" not in f.filename and not f.filename.startswith("<frozen")]
    return f"{frames[-1].filename}:{frames[-1].lineno}" if frames else ""


def describe_value(v, limit: int = 60) -> str:
    """A short description of a returned value for a verdict: its type and a clipped repr."""
    text = repr(v)
    if len(text) > limit:
        text = text[:limit - 3] + "..."
    return f"{type(v).__name__} {text}"
