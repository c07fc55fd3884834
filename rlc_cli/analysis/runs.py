"""Run bookkeeping from the files alone: find runs, their status, overrides, config and headline metrics.

Used by `rlc ls`, `rlc diff`, `rlc tag`, `rlc resume` (cli.py). A run is a directory with a `meta.json`.
"""

from __future__ import annotations

import json
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

import yaml


@dataclass
class Run:
    path: Path
    meta: dict
    summary: dict | None
    overrides: list[str] = field(default_factory=list)

    @property
    def status(self) -> str:
        """meta's status; a RUNNING run whose process is gone (same host) reads KILLED."""
        st = self.meta.get("status", "?")
        if st == "RUNNING" and self.meta.get("host") == socket.gethostname():
            pid = self.meta.get("pid")
            if isinstance(pid, int) and not _alive(pid):
                return "KILLED"
        return st

    @property
    def tags(self) -> list[str]:
        return list(self.meta.get("tags", []))

    def config(self) -> dict:
        p = self.path / ".hydra" / "config.yaml"
        return yaml.safe_load(p.read_text()) if p.is_file() else {}

    def error_line(self) -> str:
        err = self.meta.get("error") or ""
        return err.strip().splitlines()[-1][:200] if err else ""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (exited, not yet reaped) is not alive
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


def load_run(path: Path) -> Run:
    path = Path(path)
    meta_p = path / "meta.json"
    if not meta_p.is_file():
        raise FileNotFoundError(f"{path} is not a run directory (no meta.json)")
    meta = json.loads(meta_p.read_text())
    summ_p = path / "summary.json"
    summary = json.loads(summ_p.read_text()) if summ_p.is_file() else None
    ov_p = path / ".hydra" / "overrides.yaml"
    overrides = (yaml.safe_load(ov_p.read_text()) or []) if ov_p.is_file() else list(meta.get("overrides") or [])
    return Run(path=path, meta=meta, summary=summary, overrides=[str(o) for o in overrides])


def find_runs(root: Path) -> list[Run]:
    """Every run below `root` (or `root` itself), oldest first."""
    root = Path(root)
    metas = [root / "meta.json"] if (root / "meta.json").is_file() else sorted(root.rglob("meta.json"))
    runs = []
    for m in metas:
        if any(part.startswith(".") for part in m.relative_to(root).parts[:-1]):
            continue
        try:
            runs.append(load_run(m.parent))
        except (ValueError, OSError):
            continue
    return sorted(runs, key=lambda r: (r.meta.get("start") or "", str(r.path)))


def flatten(d, prefix: str = "") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out


def lookup(run: Run, key: str):
    """A value by dotted key: meta fields, then summary fields, then the resolved config."""
    for src in (run.meta, run.summary or {}):
        if key in src:
            return src[key]
    return flatten(run.config()).get(key)


def matches(run: Run, where: list[str]) -> bool:
    for cond in where:
        key, _, val = cond.partition("=")
        got = lookup(run, key)
        if got is None or str(got) != val:
            sel = [o for o in run.overrides if o == cond]
            if not sel:
                return False
    return True


def config_diff(a: Run, b: Run) -> list[tuple[str, object, object]]:
    fa, fb = flatten(a.config()), flatten(b.config())
    keys = sorted(set(fa) | set(fb))
    return [(k, fa.get(k, "<absent>"), fb.get(k, "<absent>")) for k in keys
            if fa.get(k, "<absent>") != fb.get(k, "<absent>") and k != "out_dir"]


METRICS = ("total_cost", "violations", "consistency_losses", "infeasible", "width_ratio", "final_width", "tube_mean",
           "solve_ms_median", "solve_ms_p95")


def metric_deltas(a: Run, b: Run) -> list[tuple[str, object, object, object]]:
    sa, sb = a.summary or {}, b.summary or {}
    out = []
    for k in METRICS:
        va, vb = sa.get(k), sb.get(k)
        delta = (vb - va) if isinstance(va, (int, float)) and isinstance(vb, (int, float)) else None
        out.append((k, va, vb, delta))
    return out
