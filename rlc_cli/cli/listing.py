"""`rlc list`: the config groups and their options, built-in and plugged-in."""

from __future__ import annotations

from typing import Annotated

import typer

from ..compose import conf_dir


def list_options(plain: Annotated[bool, typer.Option("--plain", help="tab-separated lines instead of a table")]
                 = False) -> None:
    """Config groups and their options (built-in and plugged-in), with a one-line description and the source."""
    import yaml
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from ..analysis.runs import Damaged, read_yaml
    from ..analysis.runs import plain as text
    from ..compose import plugin_dirs
    root = conf_dir()
    defaults = {}
    for entry in yaml.safe_load((root / "config.yaml").read_text()).get("defaults", []):
        if isinstance(entry, dict):
            defaults.update(entry)
    rows, unreadable = [], []
    for source, base in [("built-in", root), *[(s, d) for s, d in plugin_dirs()]]:
        for f in sorted(base.rglob("*.yaml")):
            rel = f.relative_to(base).with_suffix("")
            if len(rel.parts) < 2:
                continue
            split = 2 if rel.parts[0] == "hydra" and len(rel.parts) > 2 else 1  # hydra/launcher/NAME
            group, option = "/".join(rel.parts[:split]), "/".join(rel.parts[split:])
            try:  # a regular file of bounded size, UTF-8, YAML (never a FIFO waited on, never a traceback)
                data = read_yaml(base, str(f.relative_to(base)), dict) or {}
            except Damaged as e:
                data = {"description": f"(unreadable: {e.reason})"}
                unreadable.append(f"rlc: cannot read {text(f)}: {e.reason}")
            desc = data.get("description", "") if isinstance(data, dict) else ""
            if isinstance(data, dict) and not desc and isinstance(data.get("experiment"), dict):
                desc = data["experiment"].get("description", "")
            if isinstance(data, dict) and data.get("_target_"):
                desc = f"{desc} (class {data['_target_']})".strip()
            mark = " (default)" if source == "built-in" and defaults.get(group) == option else ""
            rows.append((group, option + mark, desc, source if source == "built-in" else f"{source}: {base}"))
    rows.append(("hydra/launcher", "basic (default), joblib, submitit_local",
                 "serial, parallel local processes, or subprocesses (-m only); submitit_slurm / slurm with the "
                 "[slurm] extra, ray with [ray]", "hydra"))
    if plain:
        for r in rows:
            typer.echo("\t".join(r))
        return _report_unreadable(unreadable)
    t = Table(title="rlc config groups (choose with group=option)")
    for c in ("group", "option", "description", "source"):
        t.add_column(c)
    for r in rows:
        t.add_row(*(escape(c) for c in r))
    Console(width=max(160, Console().width)).print(t)
    _report_unreadable(unreadable)


def _report_unreadable(lines: list[str]) -> None:
    """`rlc list`: each config file it could not read, on stderr, then exit 1 (the readable ones are listed)."""
    for line in lines:
        typer.echo(line, err=True)
    if lines:
        raise typer.Exit(code=1)
