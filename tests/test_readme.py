"""The README's library example runs and prints a converged case 1."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_library_example_runs():
    code = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md", "exec"), {})
    assert re.findall(r"^from (\S+) import", code, re.M) == ["tdcr_nlp"]  # only the public API
    printed = out.getvalue().split()
    assert printed[0] == "True"  # final.success
    assert float(printed[-1]) > 0  # the CMI


def test_readme_opens_with_the_two_commands():
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), re.S)
    assert "pip install ." in blocks[0] and "tdcr-nlp solve configs/" in blocks[0]
    assert 'pip install ".[test]"' in blocks[1] and "python -m pytest -q" in blocks[1] and "-m slow" in blocks[1]
    ci = (README.parent / ".ci" / "run").read_text().splitlines()
    assert blocks[1].strip() in ci  # CI runs exactly the README's test command, as one line


def test_the_public_api_resolves_every_name():
    import tdcr_nlp

    for name in tdcr_nlp.__all__:
        assert getattr(tdcr_nlp, name) is not None, name
