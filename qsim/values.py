"""Override values written as text: ``KEY=VALUE`` items (``--set`` on the command line, a campaign's overrides).

A value is read with TOML syntax (numbers, ``true``/``false``, ``[lists]``, ``"strings"``); anything TOML does
not read is kept as the bare word. Light: only the standard library.
"""

from __future__ import annotations

from typing import Any, Iterable

__all__ = ["parse_value", "parse_assignments"]


def parse_value(text: str) -> Any:
    """One value: TOML syntax (``1.5`` → 1.5, ``true`` → True, ``[1, 2]`` → [1, 2], ``"a b"`` → 'a b') or a
    bare word (``mujoco`` → 'mujoco')."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignments(items: Iterable[str], flag: str = "--set") -> dict[str, Any]:
    """``["k=v", ...]`` → ``{k: parse_value(v)}`` (key and value stripped of surrounding blanks; a later item
    wins). Raise ``ValueError`` naming ``flag`` for an item without ``=`` or with an empty key."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{flag}: expected KEY=VALUE, got {item!r}")
        out[key.strip()] = parse_value(value.strip())
    return out
