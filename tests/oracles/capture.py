"""The matplotlib Figure objects a call saves, by file name (figure tests inspect them, not the pixels)."""


def capture_figures(monkeypatch) -> dict:
    """``{file name: Figure}`` filled as ``Figure.savefig`` is called (patched for the test)."""
    from matplotlib.figure import Figure

    drawn, orig = {}, Figure.savefig

    def grab(self, path, *a, **k):
        drawn[str(path).rsplit("/", 1)[-1]] = self
        return orig(self, path, *a, **k)

    monkeypatch.setattr(Figure, "savefig", grab)
    return drawn
