"""The README's sample outputs are what rlc prints (issue 30: its sample error for `controller.horzon` had gone
stale). Every ```text block of README.md whose lines start with `$ rlc ...` is a transcript: each command is run
here (in-process, in an empty folder) and its output must be the lines that follow it, exactly; the Validation
section's promise that such a command exits with code 2 and creates no run directory is checked with it."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rlc_cli.cli import app

README = Path(__file__).resolve().parents[1] / "README.md"


def transcripts(text: str) -> list[tuple[str, list[str]]]:
    """(command, expected output lines) for every `$ rlc` line of the README's ```text blocks."""
    out: list[tuple[str, list[str]]] = []
    inside, current = False, None
    for line in text.splitlines():
        if line.startswith("```"):
            inside, current = line.strip() == "```text" and not inside, None
            continue
        if not inside:
            continue
        if line.startswith("$ rlc "):
            current = (line[2:], [])
            out.append(current)
        elif current is not None and line.strip():
            current[1].append(line.rstrip())
    return [t for t in out if t[1]]


def test_the_readme_has_transcripts():
    cmds = [c for c, _ in transcripts(README.read_text())]
    assert "rlc run controller.horzon=30" in cmds and len(cmds) >= 3


@pytest.mark.parametrize(("command", "expected"), transcripts(README.read_text()), ids=lambda v: str(v)[:40])
def test_a_readme_transcript_is_what_rlc_prints(command, expected, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, shlex.split(command)[1:])
    got = [ln.rstrip() for ln in r.output.splitlines() if ln.strip()]
    assert got == expected
    if command.startswith("rlc run "):
        assert r.exit_code == 2 and not (tmp_path / "runs").exists()  # README: exit 2, no run directory
