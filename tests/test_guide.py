"""The user guide cannot drift: `mkdocs build --strict` (the documented command) succeeds into a
scratch directory, drawing every figure, and every ```python block of docs/*.md runs (in order,
one namespace per page, in a scratch directory), as tests/test_readme.py does for the README."""

import re
import subprocess
import sys
from pathlib import Path

import matplotlib
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FENCE = re.compile(r"```(\w*)\n(.*?)```", re.S)
PAGES = sorted(DOCS.glob("*.md"))


def _python_blocks(page: Path) -> list[str]:
    return [body for lang, body in FENCE.findall(page.read_text()) if lang == "python"]


def test_guide_has_its_pages_and_examples():
    names = {p.stem for p in PAGES}
    assert {
        "index",
        "concepts",
        "verdicts",
        "simulation",
        "conjecture",
        "large",
        "leaders",
        "atlas",
        "install",
    } <= names
    assert sum(len(_python_blocks(p)) for p in PAGES) >= 15
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in PAGES:  # every page is in the navigation
        assert f": {page.name}" in nav, page.name


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_guide_python_blocks_run(page, tmp_path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__guide__"}
    for k, block in enumerate(_python_blocks(page)):
        try:
            exec(compile(block, f"docs/{page.name} python block {k + 1}", "exec"), namespace)
        except Exception as exc:  # name the block that failed
            pytest.fail(f"docs/{page.name} python block {k + 1} raised {type(exc).__name__}: {exc}\n{block}")
    import matplotlib.pyplot as plt

    plt.close("all")


def test_guide_builds_strictly_with_its_figures(tmp_path):
    site = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "WARNING" not in done.stderr, done.stderr
    html = (site / "index.html").read_text()
    assert "bearingrs user guide" in html
    figures = site / "figures"
    for name in ("fig1", "fig4", "fig5", "fig6", "fig7", "conjecture", "trajectory-3d", "knn-2000", "leaders-2d"):
        png = figures / f"{name}.png"
        assert png.is_file() and png.stat().st_size > 5_000, name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Every figure a page shows was built, and every page was rendered.
    for page in PAGES:
        for ref in re.findall(r"\]\((figures/[\w.-]+)\)", page.read_text()):
            assert (site / ref).is_file(), f"{page.name} shows {ref}"
    assert (site / "conjecture" / "index.html").is_file()
