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


# the project's text files: everything but version control, caches, builds, outputs and binary files
_SKIP_DIRS = {".git", "__pycache__", "build", "dist", "results", "node_modules"}
_BINARY = {".png", ".jpg", ".rrd", ".nbc", ".nbi", ".pyc", ".so", ".parquet", ".whl", ".gz", ".zip"}


def _project_files():
    for p in sorted(ROOT.rglob("*")):
        rel = p.relative_to(ROOT)
        if any(part in _SKIP_DIRS or part.startswith(".") and part != ".ci" or part.endswith(".egg-info")
               for part in rel.parts[:-1]) or not p.is_file() or p.suffix in _BINARY:
            continue
        try:
            yield rel.as_posix(), p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue


def _correction_rows() -> dict[int, list[str]]:
    """docs/equations.md §1: E number -> the cells of its row (E, eq., printed, corrected, kind, code)."""
    page = _text(ROOT / "docs" / "equations.md")
    rows = {}
    for line in page.splitlines():
        m = re.match(r"^\| E(\d+) \|", line)
        if m:
            rows[int(m.group(1))] = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
    return rows


def test_every_correction_the_code_cites_is_explained():
    """The code cites the paper's corrections as E1…E32; docs/equations.md states every one of them, each with
    the paper's printed form and the corrected one, and every E number cited anywhere in the project (code,
    tests, models, docs) is one of them."""
    cited = {}
    for rel, text in _project_files():
        if rel == "docs/equations.md":
            continue
        for n in re.findall(r"\bE([0-9]{1,2})\b", text):
            cited.setdefault(int(n), set()).add(rel)
    assert cited and max(cited) <= 32, sorted(cited)
    rows = _correction_rows()
    assert set(rows) == set(range(1, 33)), f"docs/equations.md §1 should state E1…E32, has {sorted(rows)}"
    assert set(cited) <= set(rows), {n: sorted(f) for n, f in cited.items() if n not in rows}
    for n, cells in rows.items():
        assert len(cells) == 6, (n, cells)
        e, eq, printed, corrected = cells[:4]
        assert eq and len(printed) >= 3 and len(corrected) >= 3 and printed != corrected, \
            f"E{n}: expected the printed and the corrected form, got {cells}"
    # the code's own citations are in docs/equations.md's table
    code = {n for n, files in cited.items() if any(f.startswith(("qsim/", "viz/", "scenarios/")) for f in files)}
    assert code, "the pattern found no citation in the code"


def test_no_project_file_cites_a_file_outside_the_project():
    """The reference users read ships with the project (docs/equations.md): no file, comment or message names
    the development reference outside the repository."""
    outside = ("EQUATIONS" + ".md", "../" + "shared", "paper" + ".md")
    hits = [f"{rel}:{i}: {line.strip()[:120]}" for rel, text in _project_files()
            for i, line in enumerate(text.splitlines(), 1) if any(o in line for o in outside)]
    assert not hits, "files citing a file outside the project:\n" + "\n".join(hits)


def test_every_section_of_equations_md_cited_exists():
    """``docs/equations.md §2.5.7`` in the code and the links ``[equations §0.5]`` to ``equations.md`` anchors in
    the pages name a section (a numbered heading) of docs/equations.md, and each link's anchor is that heading's."""
    page = _text(ROOT / "docs" / "equations.md")
    heads = {}
    for m in re.finditer(r"^#{2,4} (\d+(?:\.\d+)*)\.? .*$", page, re.M):
        title = m.group(0).lstrip("#").strip()
        heads[m.group(1)] = re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")
    bad, n = [], 0
    for rel, text in _project_files():
        for m in re.finditer(r"(?:docs/equations\.md|equations) §(\d+(?:\.\d+)*)((?:[,–-] ?§?\d+(?:\.\d+)*)*)", text):
            for num in [m.group(1), *re.findall(r"(\d+(?:\.\d+)*)", m.group(2))]:
                n += 1
                if num not in heads:
                    bad.append(f"{rel}: §{num}")
        for m in re.finditer(r"\]\((?:docs/)?equations\.md#([^)]+)\)", text):
            n += 1
            if m.group(1) not in heads.values():
                bad.append(f"{rel}: #{m.group(1)}")
    assert n > 50, f"the pattern found only {n} citations"
    assert not bad, f"citations of docs/equations.md sections that do not exist: {bad}"


def test_the_readme_example_prints_what_the_readme_says_and_reaches_its_target():
    """The README's Python example, run as written: its output is the block the README shows under it (the
    numbers re-measured when mujoco or numba moves them), the hop ends at its target and the NEES is read
    against its band."""
    readme = _text(ROOT / "README.md")
    m = re.search(r"^```python\n(import qsim\n.*?)^```\n\nprints \([^)]*\)\n\n```\n(.*?)^```", readme, re.S | re.M)
    assert m, "the README's example is followed by what it prints"
    code, shown = m.groups()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout == shown, f"the README shows\n{shown}\nthe example prints\n{r.stdout}"
    final = re.search(r"final position \[m\]: \[([^\]]+)\]", r.stdout).group(1).split()
    assert abs(float(final[0]) - 0.5) < 5e-3 and abs(float(final[2]) - 1.0) < 5e-3, final
    assert "consistent if inside [" in r.stdout, r.stdout
