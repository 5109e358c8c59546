"""Run options for looking at a run (``--record``, ``--spawn``, ``--serve``/``--bind``, ``--connect``,
``--plots``), validated at the edge. Importing this module does not import rerun or matplotlib."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["ViewOptions", "DEFAULT_BIND", "DEFAULT_GRPC_PORT", "DEFAULT_WEB_PORT", "check_connect_url"]

DEFAULT_BIND = "127.0.0.1"  # --serve listens on loopback unless --bind says otherwise
DEFAULT_GRPC_PORT = 9876    # rerun's default gRPC port
DEFAULT_WEB_PORT = 9090     # rerun's default web-viewer port


def check_connect_url(url: str) -> str:
    """A viewer URL for ``--connect``: ``rerun+http://HOST:PORT/proxy`` (or rerun://, rerun+https://)."""
    if not isinstance(url, str) or not url.startswith(("rerun://", "rerun+http://", "rerun+https://")) \
            or not url.rstrip("/").endswith("/proxy"):
        raise ValueError(f"--connect: expected a URL like rerun+http://127.0.0.1:9876/proxy, got {url!r}")
    return url


@dataclass(frozen=True)
class ViewOptions:
    """Where a run goes besides the summary: ``record`` (.rrd file), ``spawn`` (native viewer),
    ``serve`` (web viewer on ``bind``), ``connect`` (a running viewer's URL), ``plots`` (PNG folder)."""

    record: str | None = None
    spawn: bool = False
    serve: bool = False
    bind: str = DEFAULT_BIND
    connect: str | None = None
    plots: str | None = None
    grpc_port: int = DEFAULT_GRPC_PORT
    web_port: int = DEFAULT_WEB_PORT

    def __post_init__(self) -> None:
        live = [name for name, on in (("--spawn", self.spawn), ("--serve", self.serve),
                                      ("--connect", self.connect is not None)) if on]
        if len(live) > 1:
            raise ValueError(f"{live[1]}: expected at most one of --spawn, --serve, --connect, got {' and '.join(live)}")
        if self.record is not None:
            if not str(self.record).endswith(".rrd"):
                raise ValueError(f"--record: expected a file name ending in .rrd, got {self.record!r}")
            parent = Path(self.record).resolve().parent
            if not parent.is_dir():
                raise ValueError(f"--record: expected an existing folder for the file, got {str(parent)!r}")
        if self.connect is not None:
            check_connect_url(self.connect)
        if self.bind != DEFAULT_BIND and not self.serve:
            raise ValueError(f"--bind: only used with --serve, got --bind {self.bind} without it")

    @property
    def records(self) -> bool:
        return bool(self.record or self.spawn or self.serve or self.connect)


    @classmethod
    def from_args(cls, args) -> "ViewOptions | None":
        """From ``qsim run`` arguments; None when nothing beyond the summary is asked for."""
        o = cls(record=getattr(args, "record", None), spawn=bool(getattr(args, "spawn", False)),
                serve=bool(getattr(args, "serve", False)), bind=getattr(args, "bind", DEFAULT_BIND) or DEFAULT_BIND,
                connect=getattr(args, "connect", None), plots=getattr(args, "plots", None))
        return o if (o.records or o.plots) else None
