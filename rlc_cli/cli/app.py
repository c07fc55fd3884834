"""`rlc`: the command line. `rlc run` hands its raw tokens to a `@hydra.main` task.

Before Hydra runs (and so before any run directory exists) every job of the command line is composed with the
Compose API and validated with pydantic; a typo, a bad value or an impossible combination exits with code 2 and a
message that names the field.

This module is the Typer app: its help formatting and the table of its commands, in the order `rlc --help` lists
them; each command lives in the module of its group, the checks and messages they share in common.py.
"""

from __future__ import annotations

import typer
from typer.core import TyperGroup

from . import archive, bench, bookkeeping, compare, listing, new, plot, reproduce, resume, run, view


def reflow(doc: str | None) -> str | None:
    """A docstring as help text: each paragraph on one line (rich wraps it to the terminal), paragraphs apart by a
    blank line; a paragraph that starts with click's no-rewrap mark `\\b` is kept as written."""
    if not doc:
        return doc
    import inspect
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join(p if p.startswith("\b") else " ".join(p.split()) for p in paragraphs)


def first_sentence(doc: str | None) -> str:
    """The first sentence of a docstring's first paragraph, on one line: up to the first ".", "!" or "?" that a
    space and then a capital, a backquote, a quote or a parenthesis follow (so "e.g. .archive/" goes on)."""
    import re
    first = " ".join((reflow(doc) or "").split("\n\n")[0].split())
    return re.split(r"(?<=[.!?])\s+(?=[A-Z`\"(])", first, maxsplit=1)[0]


class CommandGroup(TyperGroup):
    """rlc's command group: help that reads as whole sentences at any width (issue 30). Typer's rich help keeps a
    docstring's single line breaks in the commands list and in every paragraph after the first, so a docstring
    wrapped at 120 columns printed half-empty lines in mid-sentence; here each paragraph is one line, which rich
    wraps to the terminal, and the commands list shows each command's first sentence."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.help = reflow(self.help)
        for cmd in self.commands.values():
            cmd.help = reflow(cmd.help)
            cmd.short_help = cmd.short_help or first_sentence(cmd.help)


app = typer.Typer(no_args_is_help=True, add_completion=True, cls=CommandGroup,
                  help="rlc: a laboratory for robust, adaptive and learning control.\n\n"
                       "`rlc run --help` shows Hydra's help with the config groups; `rlc list` describes every "
                       "option.")


def _plain_help() -> None:
    """Typer (0.29) writes every flag's type as `<bool>` and a required argument as `{run_dir}` in --help; print a
    flag without a type and an argument as RUN_DIR (required) or [RUN_DIR], click's convention."""
    from typer import core
    if not hasattr(core.TyperOption, "display_type_rich") or not hasattr(core.TyperArgument, "_usage_display_name"):
        return
    typed = core.TyperOption.display_type_rich

    def display_type_rich(self, ctx):
        return None if (self.is_flag or self.count) else typed(self, ctx)

    def usage_name(self):
        name = str(self.metavar or self.name).upper()
        return (name if self.required else f"[{name}]") + ("..." if self.nargs != 1 else "")
    core.TyperOption.display_type_rich = display_type_rich
    core.TyperArgument._usage_display_name = usage_name


_plain_help()

# the commands, in the order `rlc --help` lists them
app.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
            add_help_option=False)(run.run)
app.command("list")(listing.list_options)
app.command()(bookkeeping.show)
app.command()(new.new)
app.command()(bench.bench)
app.command("ls")(bookkeeping.ls)
app.command()(bookkeeping.diff)
app.command()(bookkeeping.tag)
app.command()(bookkeeping.note)
app.command()(archive.archive)
app.command()(archive.rm)
app.command()(resume.resume)
app.command()(view.view)
app.command()(plot.plot)
app.command()(compare.compare)
app.command()(compare.report)
app.command()(reproduce.reproduce)


def main() -> None:
    """The `rlc` command (console script, `python -m rlc_cli.cli`). `rlc run` starts with Python's cyclic garbage
    collector off: its start-up (imports, composition, validation, the build) is bounded work whose collections
    found next to nothing and cost 0.1-0.3 s a run; the job turns it back on before its loop, with what start-up
    made frozen out of later collections (runner.task.collect_from_here), and a run that reaches no job turns it
    back on when the command ends. Every command ends with the heap frozen, so the interpreter's exit does not
    traverse it once more (0.3-0.5 s of a run's wall time). docs/performance.md, "Single-run overhead"."""
    import gc
    import sys
    if sys.argv[1:2] == ["run"]:
        gc.disable()
    try:
        app()
    finally:
        gc.enable()
        gc.freeze()
