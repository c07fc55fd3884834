"""Drop from conf/<group>/*.yaml every key whose value equals the default of its pydantic class (rlc_cli/compose.py:
register_defaults merges those defaults under the option), keeping comments and the order of what stays.

    .venv/bin/python tools/minimize_yaml.py [FILE ...]   # default: every plant, controller, uncertainty, scenario,
                                                         # runner and logging option
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
IDENTITY = {"name", "description", "_target_", "defaults"}
HEADER = ("# Only what differs from the defaults of the class's pydantic Config; every key and its default:\n"
          "#   rlc run {group}={option} --cfg job\n")


def same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return a == b


def blocks(lines: list[str], indent: int) -> list[tuple[str | None, list[str]]]:
    """(key, lines) for each key at `indent` spaces; comment/blank lines before a key stay with the previous block."""
    out: list[tuple[str | None, list[str]]] = [(None, [])]
    pat = re.compile(r"^" + " " * indent + r"([A-Za-z_][\w]*):")
    for line in lines:
        m = pat.match(line)
        if m and (len(line) - len(line.lstrip(" "))) == indent:
            out.append((m.group(1), [line]))
        else:
            out[-1][1].append(line)
    return out


def minimize(text: str, default: dict) -> str:
    raw = yaml.safe_load(text) or {}
    kept: list[str] = []
    for key, lines in blocks(text.splitlines(keepends=True), 0):
        if key is None or key in IDENTITY or key not in default:
            kept += lines
            continue
        value = raw[key]
        if same(value, default[key]):
            continue
        if isinstance(value, dict) and isinstance(default[key], dict):
            head, *body = lines
            sub = [ln for k, ls in blocks(body, 2) for ln in ls
                   if k is None or k not in default[key] or not same(value[k], default[key][k])]
            kept += [head] + sub
            continue
        kept += lines
    return "".join(kept)


def default_for(path: Path) -> dict | None:
    from rlc_cli import registry
    from rlc_cli.compose import default_node
    from rlc_cli.config import LoggingCfg, RunnerCfg
    group = path.parent.name
    if group in ("runner", "logging"):
        return default_node(RunnerCfg if group == "runner" else LoggingCfg)
    if group not in registry.GROUPS:
        return None
    name = (yaml.safe_load(path.read_text()) or {}).get("name", path.stem)
    e = registry.builtins(group).get(name)
    return default_node(e.config) if e else None


def main(argv: list[str]) -> int:
    files = [Path(a).resolve() for a in argv] or sorted(p for g in ("plant", "controller", "uncertainty", "scenario", "runner",
                                                           "logging") for p in (ROOT / "conf" / g).glob("*.yaml"))
    for path in files:
        default = default_for(path)
        if default is None:
            continue
        before = path.read_text()
        after = minimize(before, default)
        if after != before and HEADER not in after:
            after = HEADER.format(group=path.parent.name, option=path.stem) + after
        if after != before:
            path.write_text(after)
            print(f"{path.relative_to(ROOT)}: {len(before.splitlines())} -> {len(after.splitlines())} lines")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
