"""What every report figure shares: safe file names, one (colour, line style) per variant, the run's events
as vertical lines on the time plots, and the test for a variant that flies away from the others.

* :func:`safe_name` maps a label to letters, digits, ``-`` and ``_`` ("wind + gust, rotor drag" →
  "wind_gust_rotor_drag", "loss 1%" → "loss_1pct"); :func:`unique_names` makes them distinct per variant.
* :func:`variant_style` gives variant j the colour ``tab10[j % 10]`` and the line style
  ``(solid, dashed, dotted, dash-dot)[((j % 10) // 4 + j // 10) % 4]``: the first four variants are solid,
  the next four dashed, the next two dotted, and each repeat of a colour takes the next style, so no two of
  the first 40 variants share both (the test checks it).
* :func:`run_events` lists a run's events from ``Result.events`` (waypoint switches, fault onsets, battery,
  crash) and, what the loop does not note, from its scenario: the 1 − cos gust (onset to onset + L/V_c) and
  the vision outages (``sensors.vision.outages``). :func:`mark_events` draws them: a vertical line per event,
  a shaded span per interval, and a small label on the top axes of each column.
* :func:`flyaways`: a variant whose largest error exceeds ``FLYAWAY_RATIO`` (10) × the median of the other
  variants' largest errors flies away; the figures then clip their linear axes to the others' range (the
  clipped variant marked in the legend and by a triangle where it leaves the axes) and draw the error norm on
  a log axis, which shows every variant.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass

import numpy as np

__all__ = ["safe_name", "unique_names", "variant_style", "Event", "run_events", "merge_events", "mark_events",
           "flyaways", "FLYAWAY_RATIO", "COLORS", "LINESTYLES", "EVENT_STYLE"]

COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
          "#17becf")  # matplotlib's tab10
LINESTYLES = ("-", "--", ":", "-.")
FLYAWAY_RATIO = 10.0

# colour, line style and label prefix of each kind of event
EVENT_STYLE = {"waypoint": ("0.55", ":"), "fault": ("#d62728", "--"), "battery": ("#d62728", "--"),
               "crash": ("k", "-"), "gust": ("#17becf", "--"), "vision": ("#9467bd", "--"), "event": ("0.3", "-.")}


def safe_name(label: str) -> str:
    """``label`` as a file-name part of letters, digits, ``-`` and ``_`` only (accents dropped, ``%`` as
    "pct", every other run of characters one ``_``); "variant" when nothing is left."""
    s = unicodedata.normalize("NFKD", str(label)).encode("ascii", "ignore").decode("ascii")
    s = s.replace("%", "pct")
    s = re.sub(r"[^A-Za-z0-9_-]+", "_", s)
    s = re.sub(r"_+", "_", s).strip("_")
    return s or "variant"


def unique_names(labels) -> dict[str, str]:
    """label → its :func:`safe_name`, made distinct (``_2``, ``_3``, ... on a repeat)."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for label in labels:
        base = name = safe_name(label)
        k = 2
        while name in used:
            name, k = f"{base}_{k}", k + 1
        used.add(name)
        out[label] = name
    return out


def variant_style(j: int) -> dict:
    """Colour and line style of the j-th variant (see the module docstring)."""
    return {"color": COLORS[j % 10], "ls": LINESTYLES[((j % 10) // 4 + j // 10) % 4]}


@dataclass(frozen=True)
class Event:
    t: float
    kind: str            # waypoint, fault, battery, crash, gust, vision, event
    label: str           # the short text drawn on the figure
    text: str            # the full text (Result.events)
    t_end: float | None = None  # an interval (gust, vision outage)


def _short(text: str, n: int = 28) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


def _from_text(t: float, text: str) -> Event:
    low = text.lower()
    if low.startswith("waypoint"):
        m = re.match(r"waypoint (\S+)", text)
        return Event(t, "waypoint", f"wp {m.group(1)}" if m else "waypoint", text)
    if low.startswith("crash"):
        return Event(t, "crash", "crash", text)
    if low.startswith("fault"):
        return Event(t, "fault", _short("fault: " + text.split(":", 1)[-1].strip()), text)
    if low.startswith("battery"):
        return Event(t, "battery", "battery low", text)
    return Event(t, "event", _short(text), text)


def run_events(res) -> list[Event]:
    """The events of one run, in time order: ``res.events`` and, from the scenario, the gust and the vision
    outages. Waypoint switches at the first sample (the first waypoint, active from the start) are left out."""
    t0 = None
    S = getattr(res, "series", None) or {}
    if "t" in S and len(S["t"]):
        t0 = float(S["t"][0])
    out = []
    for t, text in getattr(res, "events", None) or []:
        ev = _from_text(float(t), str(text))
        if ev.kind == "waypoint" and t0 is not None and ev.t <= t0 + 1e-9:
            continue
        out.append(ev)
    sc = getattr(res, "scenario", None)
    if sc is not None:
        try:
            aero = sc.aero_settings()
            if aero.gust_amplitude:
                on = float(aero.gust_onset)
                out.append(Event(on, "gust", f"gust {abs(aero.gust_amplitude):g} m/s",
                                 f"1 − cos gust {aero.gust_amplitude:g} m/s from {on:g} s",
                                 on + float(aero.gust_length) / float(aero.V_c)))
        except Exception:  # a scenario without aero settings (a stand-in in a test)
            pass
        try:
            vision = sc.sensor_configs().get("vision")
            for a, b in getattr(vision, "outages", ()) or ():
                out.append(Event(float(a), "vision", "vision lost", f"vision outage {a:g}–{b:g} s", float(b)))
        except Exception:
            pass
    return sorted(out, key=lambda e: e.t)


def merge_events(per_run: dict) -> list[tuple[Event, str | None]]:
    """The events of several runs (label → [Event]) for one overlaid figure: an event every run shares (same
    time, kind and text) once; the same kind at the same time with different texts (each variant's fault)
    once under its kind; any other event with the run's label, e.g. "crash (out)". Returns (event, label or
    None) pairs, the label naming the run an event belongs to."""
    n = len(per_run)
    groups: dict[tuple, list] = {}
    for label, evs in per_run.items():
        for ev in evs:
            groups.setdefault((round(ev.t, 6), ev.kind, ev.t_end), []).append((label, ev))
    out = []
    for (_, kind, _), items in groups.items():
        labels = {lab for lab, _ in items}
        texts = {ev.label for _, ev in items}
        ev = items[0][1]
        if n == 1 or (len(labels) == n and len(texts) == 1):
            out.append((ev, None))
        elif kind != "crash" and len(labels) > 1:
            name = {"fault": "fault onset", "battery": "battery low"}.get(kind, ev.label if len(texts) == 1 else kind)
            out.append((Event(ev.t, kind, f"{name} ({len(labels)} variants)", ev.text, ev.t_end), None))
        else:
            for lab, e in items:
                out.append((Event(e.t, e.kind, f"{e.label} ({lab})", e.text, e.t_end), lab))
    return sorted(out, key=lambda p: p[0].t)


def mark_events(axes, events, label_axes=(), colors: dict | None = None) -> list:
    """Draw ``events`` ([Event] or (Event, run label) pairs from :func:`merge_events`) on every axes of
    ``axes``: a vertical line at each event (a shaded span for an interval), labelled on ``label_axes``
    (the top axes). ``colors``: run label → colour for the events of one run (a crash of one variant).
    Returns the artists (lines and spans)."""
    pairs = [(e, None) if isinstance(e, Event) else e for e in events]
    label_axes = list(label_axes)
    artists = []
    for a in axes:
        for ev, run in pairs:
            color, ls = EVENT_STYLE.get(ev.kind, EVENT_STYLE["event"])
            if run is not None and colors and run in colors:
                color = colors[run]
            if ev.t_end is not None:
                artists.append(a.axvspan(ev.t, ev.t_end, color=color, alpha=0.10, lw=0, label=f"_{ev.kind}"))
            artists.append(a.axvline(ev.t, color=color, ls=ls, lw=0.9, alpha=0.8, label=f"_event {ev.kind}"))
            if a in label_axes:
                a.text(ev.t, 0.98, " " + ev.label, transform=a.get_xaxis_transform(), rotation=90, ha="right",
                       va="top", fontsize=6.5, color=color, clip_on=True,
                       bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.6})
    return artists


def flyaways(maxima: dict, ratio: float = FLYAWAY_RATIO) -> set:
    """The labels whose largest error exceeds ``ratio`` × the median of the other labels' largest errors
    (label → max, None or NaN for a run without one); empty for fewer than two runs."""
    vals = {k: float(v) for k, v in maxima.items() if v is not None and np.isfinite(v)}
    if len(vals) < 2:
        return set()
    out = set()
    for k, v in vals.items():
        others = [x for j, x in vals.items() if j != k]
        med = float(np.median(others))
        if v > ratio * max(med, 1e-12):
            out.add(k)
    if len(out) == len(vals):  # every run far from every other: nothing to clip against
        return set()
    return out
