"""Looking at a run: rerun recordings with a default blueprint (:mod:`viz.recorder`, layout in
:mod:`viz.layout`, :mod:`viz.blueprint`), report figures (:mod:`viz.plots`), and ``qsim view``
(:mod:`viz.view`: a recording in the native or web viewer, or screenshotted in headless chromium).

A plain ``qsim run`` imports none of this; the runner imports it when a recording or figures are
asked for. Importing :mod:`viz` itself is cheap: rerun and matplotlib load with the submodules.
"""

from viz.options import ViewOptions

__all__ = ["ViewOptions", "RerunRecorder", "Session"]


def __getattr__(name):
    if name in ("RerunRecorder", "Session"):
        from viz import recorder

        return getattr(recorder, name)
    raise AttributeError(f"module 'viz' has no attribute {name!r}")
