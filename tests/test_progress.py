"""Progress on stderr (tdcr_nlp.progress): a tqdm bar with rate and ETA on a terminal, plain periodic lines
otherwise, nothing when disabled."""

from __future__ import annotations

import io

from tdcr_nlp import progress as progress_module
from tdcr_nlp.progress import Progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_when_not_a_terminal(monkeypatch):
    monkeypatch.setattr(progress_module, "PLAIN_EVERY_S", 0.0)
    stream = io.StringIO()
    bar = Progress(4, initial=1, unit="scene", label="robustness", stream=stream)
    for i in range(3):
        bar.update(f"scene {i}: ok")
    bar.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 3
    assert lines[0].startswith("robustness: [2/4] 50%,") and "scenes/s" in lines[0] and "ETA" in lines[0]
    assert lines[-1].startswith("robustness: [4/4] 100%,") and lines[-1].endswith("scene 2: ok")
    assert "\r" not in stream.getvalue()


def test_plain_lines_are_periodic():
    stream = io.StringIO()
    bar = Progress(100, stream=stream)
    for _ in range(100):
        bar.update()
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("[1/100]") and lines[-1].startswith("[100/100]")
    assert len(lines) == 2  # the first and the last piece; the others came within PLAIN_EVERY_S


def test_a_bar_with_rate_and_eta_on_a_terminal():
    stream = Terminal()
    bar = Progress(5, unit="scene", label="robustness", stream=stream)
    for _ in range(5):
        bar.update("ok")
    bar.close()
    text = stream.getvalue()
    assert "\r" in text  # redrawn in place
    assert "5/5" in text and "scene/s" in text and "100%" in text


def test_disabled_progress_writes_nothing():
    stream = Terminal()
    bar = Progress(3, stream=stream, enabled=False)
    bar.update("x")
    bar.close()
    assert stream.getvalue() == ""
