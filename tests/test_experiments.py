"""Every experiment script imports and explains itself (`--help`), so that a change in
the library that breaks one is caught here, not when someone next runs it."""

import contextlib
import io
import pathlib
import runpy
import sys

import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"
SCRIPTS = sorted(p for p in EXPERIMENTS.glob("*.py") if not p.name.startswith("_"))


def test_every_script_is_listed():
    assert len(SCRIPTS) >= 15, [p.name for p in SCRIPTS]


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_help(script, monkeypatch):
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    monkeypatch.syspath_prepend(str(EXPERIMENTS))  # the scripts import _timing
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(script), run_name="__main__")
    assert exit_info.value.code in (0, None)
    text = out.getvalue()  # mujoco.mjx may print a line about warp on first import
    assert "usage:" in text, text[:200]
    text = text[text.index("usage:") :]
    assert "--" in text and len(text.splitlines()) > 3  # options, explained
