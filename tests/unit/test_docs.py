"""What the README and the docs/ pages name exists: every relative link, every repository path in
backticks, every ``qsim.X`` API, every ``qsim`` command option in their shell blocks, every summary field
in their tables; and their Python code blocks run (from the repository's root, as a reader would).
"""

from __future__ import annotations

import itertools
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
REPO_DIRS = ("qsim/", "viz/", "models/", "scenarios/", "campaigns/", "tests/", "docs/", "examples/", ".ci/")
# placeholders a reader fills in (scenarios/NAME.py, fig_METRIC.png, ...)
PLACEHOLDER = re.compile(r"\b(NAME|METRIC|FILE|DIR|SPEC|RUN_ID|N|X)\b|<[^>]+>|\.\.\.|…")


def _text(p: Path) -> str:
    return p.read_text(encoding="utf-8")


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


def _prose(text: str) -> str:
    """The page without its fenced code blocks."""
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def _expand_braces(s: str) -> list[str]:
    m = re.search(r"\{([^{}]*)\}", s)
    if not m:
        return [s]
    return list(itertools.chain.from_iterable(
        _expand_braces(s[:m.start()] + alt + s[m.end():]) for alt in m.group(1).split(",")))


def test_the_pages_exist_and_the_readme_links_each():
    readme = _text(ROOT / "README.md")
    linked = set(re.findall(r"\]\((docs/[^)#]+\.md)", readme))
    pages = {f"docs/{p.name}" for p in PAGES[1:]}
    assert pages - linked == set(), f"docs pages the README does not link: {sorted(pages - linked)}"
    start = readme.index("## Quick start")
    quick = readme[start:readme.index("\n## ", start + 1)]
    assert len(quick.strip().splitlines()) <= 40, f"the quick start has {len(quick.strip().splitlines())} lines (≤ 40)"
    first = _blocks(readme, "bash")[0]
    assert 'pip install -e . && qsim run point' in first, first
    assert 'pip install -e ".[test]" && qsim compile && python -m pytest' in first, first
    ci = _text(ROOT / ".ci" / "run")  # CI installs and tests as the README says: the compile step before the suite
    assert 0 < ci.index('pip install -q -e ".[test]"') < ci.index("qsim compile") < ci.index("python -m pytest -q"), ci


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_and_images_exist(page):
    missing = []
    for target in re.findall(r"\]\(([^)\s]+)\)", _prose(_text(page))):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        if not path.exists():
            missing.append(target)
    assert not missing, f"{page.name} links to missing files: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_repository_paths_in_backticks_exist(page):
    missing = []
    for code in re.findall(r"`([^`\n]+)`", _prose(_text(page))):
        for word in code.split():
            word = word.strip("(),;:").split("::")[0]
            if not word.startswith(REPO_DIRS) or PLACEHOLDER.search(word):
                continue
            for path in _expand_braces(word):
                if "*" in path:
                    if not list(ROOT.glob(path)):
                        missing.append(path)
                elif not (ROOT / path).exists():
                    missing.append(path)
    assert not missing, f"{page.name} names files that do not exist: {missing}"


def test_qsim_apis_named_in_the_pages_exist():
    names = set()
    for page in PAGES:
        for code in re.findall(r"`([^`\n]+)`", _prose(_text(page))):
            names.update(re.findall(r"\b((?:qsim|viz)(?:\.[A-Za-z_][A-Za-z0-9_]*)+)", code))
    everything = "".join(_text(p) for p in PAGES)
    names = {n for n in names if not PLACEHOLDER.search(n) and not n.endswith((".py", ".toml", ".md", ".xml"))
             and f'entry-points."{n}"' not in everything
             and f"entry-point group `{n}`" not in everything}  # an entry-point group is a name, not a module
    assert {"qsim.Scenario", "qsim.simulate", "qsim.campaign"} <= names, sorted(names)
    missing = []
    for n in sorted(names):
        try:
            pkgutil.resolve_name(n)
        except (ImportError, AttributeError) as exc:
            missing.append(f"{n} ({exc})")
    assert not missing, f"APIs the docs name that do not exist: {missing}"


def test_readme_and_docs_fields_and_keys_exist():
    """The summary fields the pages' tables list are metrics of a run; the scenario keys they name are
    Scenario fields (tracking_failed, tracking_fail_m, ...)."""
    import dataclasses

    from qsim import Scenario
    from qsim.summary import SUMMARY_FIELDS

    fields = {f.name for f in dataclasses.fields(Scenario)}
    assert {"tracking_fail_m", "noise_scale", "filter_pole"} <= fields, fields
    for page in ("scenarios.md", "estimator.md"):
        text = _text(ROOT / "docs" / page)
        table_fields, in_table = set(), False
        for line in text.splitlines():
            if line.startswith("| field | unit | meaning |"):
                in_table = True
            elif not line.startswith("|"):
                in_table = False
            elif in_table:
                table_fields.update(re.findall(r"`([a-z][a-z0-9_]*)`", line.split("|")[1]))
        known = set(SUMMARY_FIELDS) | {"crash_reason", "crash_time_s", "tilt_limited_count", "lift_clamped_count",
                                       "late_vision_replayed_steps"}
        assert table_fields, f"no summary table found in {page}"
        assert table_fields <= known, f"{page} lists fields no run reports: {sorted(table_fields - known)}"
        assert "tracking_failed" in SUMMARY_FIELDS


def _qsim_help(sub: str) -> str:
    r = subprocess.run([sys.executable, "-m", "qsim.cli", sub, "--help"], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 0, f"qsim {sub} --help exited {r.returncode}: {r.stderr}"
    return r.stdout


def test_qsim_commands_in_shell_blocks_exist_with_their_options():
    used: dict[str, set[str]] = {}
    for page in PAGES:
        for block in _blocks(_text(page), "bash"):
            for line in block.splitlines():
                for cmd in re.split(r"&&|;|\|", line.split("#")[0]):
                    words = cmd.split()
                    if len(words) >= 2 and words[0] == "qsim":
                        used.setdefault(words[1], set()).update(w.split("=")[0] for w in words[2:] if w.startswith("--"))
    assert {"run", "list", "view"} <= set(used), used
    top = subprocess.run([sys.executable, "-m", "qsim.cli", "--help"], capture_output=True, text=True, timeout=120)
    bad = []
    for sub, opts in sorted(used.items()):
        if sub not in top.stdout:
            bad.append(f"qsim {sub}")
            continue
        text = _qsim_help(sub) if opts else ""
        bad += [f"qsim {sub} {o}" for o in sorted(opts) if o not in text]
    assert not bad, f"commands or options the docs use that qsim does not have: {bad}"


SKETCH = "<!-- sketch"  # put on the line before a block that is an outline, not a program


def _python_blocks(sketches: bool):
    for page in PAGES:
        text = _text(page)
        for i, m in enumerate(re.finditer(r"^```python\n(.*?)^```", text, flags=re.S | re.M)):
            before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1]
            if before.startswith(SKETCH) == sketches:
                yield pytest.param(m.group(1), id=f"{page.name}-{i}")


def test_readme_blocks_are_programs():
    readme = _text(ROOT / "README.md")
    assert SKETCH not in readme, "every Python block of the README runs: none is marked as a sketch"


@pytest.mark.parametrize("code", list(_python_blocks(sketches=True)))
def test_sketch_blocks_compile(code):
    compile(code, "<sketch>", "exec")


@pytest.mark.parametrize("code", list(_python_blocks(sketches=False)))
def test_python_blocks_run(code, tmp_path):
    """Each Python block runs as written, from the repository's root, in a fresh interpreter."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=ROOT,
                       env={**__import__("os").environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, f"the block exited {r.returncode}:\n{code}\n--- stderr ---\n{r.stderr[-3000:]}"


def test_every_correction_the_code_cites_is_explained():
    """The code cites the paper's corrections as E1…E32; docs/equations.md explains each one it cites."""
    cited = set()
    for folder in ("qsim", "viz", "scenarios"):
        for p in (ROOT / folder).rglob("*.py"):
            cited.update(int(n) for n in re.findall(r"\bE([0-9]{1,2})\b", p.read_text(encoding="utf-8")))
    assert cited and max(cited) <= 32, sorted(cited)
    page = _text(ROOT / "docs" / "equations.md")
    explained = {int(n) for n in re.findall(r"\bE([0-9]{1,2})\b", page)}
    assert cited <= explained, f"corrections cited in the code but not in docs/equations.md: {sorted(cited - explained)}"
