"""The README cannot drift: every ```python block runs (in order, in one namespace, in a scratch
directory), and every sample of command output marked `<!-- output of: bearingrs ARGS -->` matches
what the command prints now."""

import contextlib
import io
import re
import shlex
from pathlib import Path

import matplotlib
import pytest
from bearingrs.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"
FENCE = re.compile(r"```(\w*)\n(.*?)```", re.S)
SAMPLE = re.compile(r"<!-- output of: bearingrs (.*?) -->\s*```\w*\n(.*?)```", re.S)


def _python_blocks() -> list[str]:
    return [body for lang, body in FENCE.findall(README.read_text()) if lang == "python"]


def test_readme_has_python_examples_and_output_samples():
    assert len(_python_blocks()) >= 3
    assert SAMPLE.findall(README.read_text())


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for k, block in enumerate(_python_blocks()):
        try:
            exec(compile(block, f"README.md python block {k + 1}", "exec"), namespace)
        except Exception as exc:  # name the block that failed
            pytest.fail(f"README python block {k + 1} raised {type(exc).__name__}: {exc}\n{block}")


# Gaps at rounding level (sigma ratios of order 1e15-1e17) vary with the last bits of the SVD.
ROUNDING_LEVEL_GAP = re.compile(r"\b\d\.\de\+1[4-7]\b")


@pytest.mark.parametrize("args,sample", SAMPLE.findall(README.read_text()), ids=lambda v: v[:20])
def test_readme_output_samples_match_the_real_output(args, sample):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(shlex.split(args)) == 0
    real, shown = (ROUNDING_LEVEL_GAP.sub("<gap>", text.strip()) for text in (out.getvalue(), sample))
    assert real == shown
