"""The CAN links' arithmetic and state layout shared by ``qsim.links.Link`` and the compiled loop over CAN links
(``qsim._fly.fly_links``): the receiver's acquisition poll (:func:`poll`, compiled there as well) and a link's
row of floats (``L_*``, ``Link.to_row`` / ``from_row``). A light module (no numba): ``qsim.links`` imports it, and
it is one of ``qsim._jit.KERNEL_FILES`` (an edit recompiles the kernels; an edit of ``qsim.links``, its presets
say, does not).
"""

from __future__ import annotations

import math

__all__ = ["poll", "draw_free_poll", "L_SIZE"]


def poll(t: float, acq: float) -> float:
    """The receiver's first acquisition poll at or after ``t`` [s] (polls every ``acq`` s; 1e-9 of round-off
    tolerance)."""
    return math.ceil(t / acq - 1e-9) * acq


def draw_free_poll(t: float, latency: float, jitter: float, acq: float, draws_left: int, frames: int) -> float:
    """The poll every frame of a message sent at ``t`` reaches whatever its jitter draw, or −1. A frame's poll is
    monotonic in its draw u ∈ [0, 1): when the largest possible draw leaves it at the poll of ``t + latency``,
    every frame reaches that poll, and the ``frames`` draws (at hand: ``draws_left``) are only consumed; no jitter,
    no draws. −1: the frames' polls need their draws (or fresh ones). ``Link.send``'s whole-message test, and the
    compiled loop's (``qsim._fly.link_open``)."""
    base = t + latency
    p0 = poll(base, acq)
    if jitter != 0.0 and (draws_left < frames or poll(base + jitter, acq) != p0):
        return -1.0
    return p0


# a link's row in the compiled loop (Link.to_row): on, latency, jitter, acquisition period, mailboxes, the uniform
# buffer's next index and length, messages sent and delivered, a message in flight (its arrival poll, the time it
# was measured at, its frames, its float32 values), the poll of the last message sent, held and rejected counts
L_ON, L_LAT, L_JIT, L_ACQ, L_CAP, L_UI, L_ULEN, L_SENT, L_DELIV = 0, 1, 2, 3, 4, 5, 6, 7, 8
L_PEND, L_P0, L_TM, L_NF, L_HELD, L_REJ, L_V = 9, 10, 11, 12, 13, 14, 15
L_SIZE = L_V + 6
