"""`rlc --help` and each command's `--help` read as whole sentences at any width (issue 30, "Text that is wrong or
stale": `rlc --help` broke lines mid-sentence where a docstring had its own line breaks)."""
import inspect
import re

import pytest
import typer.main
from typer.testing import CliRunner

from rlc_cli.cli import app

COMMANDS = typer.main.get_command(app).commands


def _help(*args, columns: int) -> list[str]:
    r = CliRunner().invoke(app, [*args, "--help"], env={"COLUMNS": str(columns), "TERM": "dumb"})
    assert r.exit_code == 0, r.output
    return r.output.splitlines()


def _words(text: str) -> str:
    return " ".join(text.split())


def first_sentence(doc: str) -> str:
    """The first sentence of a docstring's first paragraph, on one line: up to the first ".", "!" or "?" that a
    space and a capital, a backquote, a quote or a parenthesis follow ("e.g. .archive/" goes on)."""
    para = _words(inspect.cleandoc(doc).split("\n\n")[0])
    return re.split(r"(?<=[.!?])\s+(?=[A-Z`\"(])", para, maxsplit=1)[0]


def _command_rows(lines: list[str]) -> dict[str, str]:
    """The Commands panel of `rlc --help` as {command: its description, the wrapped lines joined}."""
    rows, name, start = {}, None, next(i for i, ln in enumerate(lines) if "Commands" in ln)
    for ln in lines[start + 1:]:
        if not ln.startswith("│"):
            break
        cell = ln.strip("│ ")
        m = re.match(r"(\S+)\s{2,}(.*)", cell)
        if m and m.group(1) in COMMANDS and ln[2] != " ":
            name = m.group(1)
            rows[name] = m.group(2)
        elif name is not None:
            rows[name] += " " + cell
    return rows


@pytest.mark.parametrize("columns", [80, 100, 120])
def test_each_command_is_listed_with_its_first_sentence_whole(columns):
    rows = _command_rows(_help(columns=columns))
    assert set(rows) == set(COMMANDS), rows
    for name, cmd in COMMANDS.items():
        want = first_sentence(cmd.help or "")
        assert want.endswith((".", ")")) and "\n" not in want, (name, want)
        assert _words(rows[name]) == want, (name, rows[name], want)


def _paragraphs(lines: list[str]) -> list[list[str]]:
    """The prose above a command's panels, as paragraphs of printed lines (a blank line between paragraphs)."""
    out, cur = [], []
    for ln in lines[lines.index(next(ln for ln in lines if ln.strip().startswith("Usage:"))) + 1:]:
        if ln.lstrip().startswith("╭"):
            break
        if ln.strip():
            cur.append(ln.rstrip())
        elif cur:
            out.append(cur)
            cur = []
    return out + ([cur] if cur else [])


@pytest.mark.parametrize("columns", [80, 120])
@pytest.mark.parametrize("name", sorted(set(COMMANDS) - {"run"}))  # `run --help` is Hydra's help (conf/)
def test_a_command_help_wraps_only_where_the_line_is_full(name, columns):
    """Each paragraph of a command's help is its docstring's paragraph, whole, and a printed line ends early only at
    the paragraph's end (a hard line break of the docstring left a half-empty line in the middle of a sentence)."""
    lines = _help(name, columns=columns)
    paragraphs = _paragraphs(lines)
    doc = [_words(p) for p in inspect.cleandoc(COMMANDS[name].help or "").split("\n\n")]
    assert [_words(" ".join(p)) for p in paragraphs] == doc, (name, paragraphs)
    for p in paragraphs:
        for line, nxt in zip(p, p[1:]):
            assert len(line) + 1 + len(nxt.split()[0]) > columns - 1, (name, columns, line, nxt)
