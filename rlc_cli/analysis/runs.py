"""Run bookkeeping from the files alone: find runs, their status, overrides, config and headline metrics.

Used by `rlc ls`, `show`, `diff`, `compare`, `plot`, `resume` (cli/). A run is a directory with a `meta.json`.

Every file of a run is read here and nowhere else (docs/outputs.md, "Damaged run directories"): a file that cannot
be parsed (truncated, not JSON, not a dict, a parquet file without its footer) never raises out of this module as a
parser error; it becomes a `Damaged` note on the run, and the run's status reads DAMAGED. Stored strings reach a
terminal only through `plain` (control characters stripped) or `markup` (also Rich-escaped).
"""

from __future__ import annotations

import json
import os
import re
import socket
import stat
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..core import layout

# ANSI CSI / OSC sequences, then any other control character except newline and tab
_ANSI = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b\][^\x07\x1b]*(?:\x07|\x1b\\)?|\x1b[@-_]?")
_CTRL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")


def plain(value, keep_newlines: bool = True) -> str:
    """A stored value as text safe for a terminal: escape sequences and control characters removed (newline and tab
    kept unless `keep_newlines` is false, then they become spaces: one line per record, as `ls --plain` needs)."""
    s = _CTRL.sub("", _ANSI.sub("", str(value)))
    return s if keep_newlines else s.replace("\n", " ").replace("\t", " ")


def markup(value) -> str:
    """A stored value for Rich: `plain` and then escaped, so `[z,z_dot]` or `[/bold]` print as written."""
    from rich.markup import escape
    return escape(plain(value))


class Damaged(Exception):
    """A file of a run that exists but cannot be read: `<run>: <file> is damaged: <reason>`."""

    def __init__(self, run: Path, name: str, reason: str):
        self.run, self.name, self.reason = Path(run), name, plain(reason, keep_newlines=False)[:300]
        super().__init__(f"{plain(self.run)}: {name} is damaged: {self.reason}")

    @property
    def short(self) -> str:
        return f"{self.name} is damaged: {self.reason}"


def _reason(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}".strip()


MAX_TEXT_BYTES = 64 * 2**20  # the largest meta.json, summary.json or .hydra/*.yaml a reader takes
MAX_DEPTH = 64  # the deepest nesting of objects and lists a reader takes (a run writes fewer than 10 levels)


def _kind(mode: int) -> str:
    for test, what in ((stat.S_ISDIR, "a directory"), (stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device")):
        if test(mode):
            return what
    return "not a file"


def exists(run: Path, name: str) -> bool:
    """Whether `run/name` is there in any form (a dangling link, a FIFO or a directory too: a reader reports such an
    entry as damaged, never as absent)."""
    return os.path.lexists(Path(run) / name)


def open_regular(run: Path, name: str):
    """`run/name` opened for reading (a binary file object) if it is a regular file; None if absent; `Damaged` if it
    is anything else (a symbolic link, a FIFO, a directory, a device: never followed, never waited on)."""
    p = Path(run) / name
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        if os.path.lexists(p):  # a dangling link
            raise Damaged(run, name, "not a regular file (a symbolic link)") from None
        return None
    except OSError as e:
        try:
            mode = os.lstat(p).st_mode
        except OSError:
            raise Damaged(run, name, _reason(e)) from None
        if not stat.S_ISREG(mode):  # O_NOFOLLOW on a link (ELOOP), a directory (EISDIR), ...
            raise Damaged(run, name, f"not a regular file ({_kind(mode)})") from None
        raise Damaged(run, name, _reason(e)) from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise Damaged(run, name, f"not a regular file ({_kind(mode)})")
    os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def _read_text(run: Path, name: str) -> str | None:
    """A regular file's text of at most MAX_TEXT_BYTES; None if absent; `Damaged` otherwise."""
    fh = open_regular(run, name)
    if fh is None:
        return None
    with fh:
        if os.fstat(fh.fileno()).st_size > MAX_TEXT_BYTES:
            raise Damaged(run, name, f"larger than {MAX_TEXT_BYTES // 2**20} MiB")
        try:
            data = fh.read(MAX_TEXT_BYTES + 1)
        except OSError as e:
            raise Damaged(run, name, _reason(e)) from None
    if len(data) > MAX_TEXT_BYTES:
        raise Damaged(run, name, f"larger than {MAX_TEXT_BYTES // 2**20} MiB")
    try:
        return data.decode()
    except UnicodeDecodeError as e:
        raise Damaged(run, name, _reason(e)) from None


def depth(value) -> int:
    """How deeply `value` nests dicts and lists (0 for a scalar), without recursion."""
    deepest, todo = 0, [(value, 1)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, dict):
            v = list(v.values())
        if isinstance(v, (list, tuple)):
            deepest = max(deepest, d)
            todo.extend((x, d + 1) for x in v if isinstance(x, (dict, list, tuple)))
    return deepest


def _bounded(run: Path, name: str, parse, text: str):
    try:
        data = parse(text)
    except RecursionError:
        raise Damaged(run, name, f"nested deeper than {MAX_DEPTH} levels") from None
    if depth(data) > MAX_DEPTH:
        raise Damaged(run, name, f"nested deeper than {MAX_DEPTH} levels")
    return data


def read_json(run: Path, name: str) -> dict | None:
    """`run/name` as a dict; None if absent; `Damaged` if it is no regular file, is larger than MAX_TEXT_BYTES,
    unreadable, not JSON, nested deeper than MAX_DEPTH or not an object."""
    text = _read_text(run, name)
    if text is None:
        return None
    try:
        data = _bounded(run, name, json.loads, text)
    except ValueError as e:  # JSONDecodeError is a ValueError
        raise Damaged(run, name, _reason(e)) from None
    if not isinstance(data, dict):
        raise Damaged(run, name, f"expected a JSON object, got {type(data).__name__}")
    return data


def read_yaml(run: Path, name: str, kind: type):
    """`run/name` (YAML) as `kind` (dict or list); None if absent; `Damaged` as `read_json`, or of another type."""
    text = _read_text(run, name)
    if text is None:
        return None
    try:
        data = _bounded(run, name, lambda t: yaml.load(t, Loader=_SAFE), text)  # the safe loader (C where built)
    except (ValueError, yaml.YAMLError) as e:
        raise Damaged(run, name, _reason(e)) from None
    if data is None:
        return kind()
    if not isinstance(data, kind):
        raise Damaged(run, name, f"expected a YAML {kind.__name__}, got {type(data).__name__}")
    return data


def read_table(run: Path, name: str):
    """A parquet file of a run as a pyarrow Table; `Damaged` if it is no regular file, is absent or cannot be read
    (e.g. truncated: no footer)."""
    return _parquet(run, name, "read_table")


def read_parquet_metadata(run: Path, name: str):
    """A parquet file's footer (pyarrow FileMetaData); `Damaged` as `read_table`."""
    return _parquet(run, name, "read_metadata")


def _parquet(run: Path, name: str, how: str):
    import pyarrow.parquet as pq
    fh = open_regular(run, name)
    if fh is None:
        raise Damaged(run, name, "missing")
    with fh:
        try:
            return getattr(pq, how)(fh)
        except Exception as e:  # noqa: BLE001 - pyarrow raises ArrowInvalid, OSError, ... for a damaged file
            raise Damaged(run, name, _reason(e)) from None


_SAFE = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
META_KEYS = ("run_id", "status")  # written by every run from its start (runner.rundir.initial_meta)
SUMMARY_KEYS = ("controller", "plant", "scenario", "seed", "iterations", "steps", "total_cost", "violations")


def step_files(run: Path) -> list[Path]:
    return sorted((Path(run) / layout.STEPS).glob(layout.ITER_GLOB))


@dataclass
class Run:
    path: Path
    meta: dict
    summary: dict | None
    overrides: list[str] = field(default_factory=list)
    damage: list[Damaged] = field(default_factory=list)  # files found damaged so far
    _config: dict | None = field(default=None, repr=False)
    _steps: object = field(default=None, repr=False)

    @property
    def status(self) -> str:
        """DAMAGED if a file of the run is damaged; else meta's status, where a RUNNING run whose process is gone
        (same host) reads KILLED."""
        if self.damage:
            return "DAMAGED"
        st = str(self.meta.get("status", "?"))
        if st == "RUNNING" and self.meta.get("host") == socket.gethostname():
            pid = self.meta.get("pid")
            if isinstance(pid, int) and not alive(pid):
                return "KILLED"
        return st

    @property
    def meta_damaged(self) -> bool:
        return any(d.name == layout.META for d in self.damage)

    @property
    def tags(self) -> list[str]:
        t = self.meta.get("tags", [])
        return [str(x) for x in t] if isinstance(t, list) else []

    def _note(self, d: Damaged) -> None:
        if all(str(x) != str(d) for x in self.damage):
            self.damage.append(d)

    def config(self) -> dict:
        """The resolved config (.hydra/config.yaml); {} if absent or damaged (noted)."""
        if self._config is None:
            try:
                self._config = read_yaml(self.path, ".hydra/config.yaml", dict) or {}
            except Damaged as d:
                self._note(d)
                self._config = {}
        return self._config

    def steps(self):
        """Every step file concatenated (pyarrow Table, cached); `Damaged` (also noted) for the first bad file."""
        if self._steps is None:
            import pyarrow as pa
            files = step_files(self.path)
            tabs = []
            for f in files:
                try:
                    tabs.append(read_table(self.path, f"steps/{f.name}"))
                except Damaged as d:
                    self._note(d)
                    raise
            try:
                self._steps = pa.concat_tables(tabs) if tabs else pa.table({})
            except Exception as e:  # noqa: BLE001 - step files of different schemas
                d = Damaged(self.path, "steps/", _reason(e))
                self._note(d)
                raise d from None
        return self._steps

    def iterations(self):
        """iterations.parquet (pyarrow Table); `Damaged` (also noted) if unreadable or absent."""
        if not exists(self.path, layout.ITERATIONS):
            d = Damaged(self.path, layout.ITERATIONS, "missing")
            self._note(d)
            raise d
        try:
            return read_table(self.path, layout.ITERATIONS)
        except Damaged as d:
            self._note(d)
            raise

    def check(self) -> list[Damaged]:
        """Check every file the commands read (JSON/YAML parsed, parquet footers read, no step file missing below
        the last one or below meta's iterations_done); the damage found, also noted on the run."""
        self.config()
        files = [f"steps/{f.name}" for f in step_files(self.path)]
        if exists(self.path, layout.ITERATIONS):
            files.append(layout.ITERATIONS)
        for name in files:
            try:
                read_parquet_metadata(self.path, name)
            except Damaged as d:  # a truncated or foreign file, a FIFO, a directory, a link
                self._note(d)
        idx = sorted(int(f.stem.split("-")[1]) for f in step_files(self.path) if f.stem.split("-")[1].isdigit())
        done = self.meta.get("iterations_done")
        logs_parquet = (self.config().get("logging") or {}).get("parquet", True) is not False
        want = max([*(i + 1 for i in idx[-1:]), *([done] if isinstance(done, int) and logs_parquet else [])],
                   default=0)
        missing = sorted(set(range(want)) - set(idx))
        if missing:
            self._note(Damaged(self.path, f"{layout.STEPS}/{layout.iter_name(missing[0])}",
                               f"missing ({len(missing)} of {want} step files absent)"))
        if self.meta.get("status") == "COMPLETED" and self.summary is None and not \
                any(d.name == layout.SUMMARY for d in self.damage):
            self._note(Damaged(self.path, layout.SUMMARY, "missing (meta.json says COMPLETED)"))
        return self.damage

    def error_line(self) -> str:
        if self.damage:
            return self.damage[0].short
        err = self.meta.get("error") or ""
        lines = str(err).strip().splitlines()
        return lines[-1][:200] if lines else ""


def alive(pid: int) -> bool:
    """Whether process `pid` runs on this machine (a zombie does not): the liveness test of `rlc ls` (KILLED) and of
    the run lock (runner/rundir.py)."""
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
    """The run at `path` (FileNotFoundError if it has no meta.json). Damaged files do not raise: they are noted in
    `Run.damage` (a damaged meta.json leaves `meta` empty), and the run's status reads DAMAGED."""
    path = Path(path)
    if not exists(path, layout.META):  # a meta.json that is no regular file is a damaged run, not no run
        raise FileNotFoundError(f"{plain(path)} is not a run directory (no meta.json)")
    damage: list[Damaged] = []

    def get(reader, *args):
        try:
            return reader(path, *args)
        except Damaged as d:
            damage.append(d)
            return None
    meta = get(read_json, layout.META) or {}
    summary = get(read_json, layout.SUMMARY)
    for name, data, keys in ((layout.META, meta, META_KEYS), (layout.SUMMARY, summary, SUMMARY_KEYS)):
        absent = [k for k in keys if k not in (data or {})]
        if absent and (data is not None and not any(d.name == name for d in damage)):
            damage.append(Damaged(path, name, f"not a run's {name} (no {', '.join(repr(k) for k in absent)})"))
    if any(d.name == layout.META for d in damage):
        meta = {}
    if any(d.name == layout.SUMMARY for d in damage):
        summary = None
    overrides = get(read_yaml, ".hydra/overrides.yaml", list)
    if overrides is None:
        overrides = meta.get("overrides") if isinstance(meta.get("overrides"), list) else []
    return Run(path=path, meta=meta, summary=summary, overrides=[str(o) for o in overrides], damage=damage)


def find_runs(root: Path) -> list[Run]:
    """Every run below `root` (or `root` itself), oldest first; damaged runs included (status DAMAGED)."""
    root = Path(root)
    metas = [root / layout.META] if exists(root, layout.META) else _metas(root)
    runs = []
    for m in metas:  # a meta.json that is a directory, FIFO or link is listed too (DAMAGED), never skipped
        if not os.path.lexists(m):
            continue
        try:
            runs.append(load_run(m.parent))
        except OSError:  # vanished meanwhile
            continue
    return sorted(runs, key=lambda r: (str(r.meta.get("start") or ""), str(r.path)))


def _metas(root: Path) -> list[Path]:
    """Every `meta.json` entry below `root`, whatever it is (a dangling link too), outside dot-directories; linked
    directories are followed, each directory once (a link cycle ends)."""
    seen, out = set(), []
    for where, dirs, files in os.walk(root, followlinks=True):
        try:
            st = os.stat(where)
        except OSError:
            dirs[:] = []
            continue
        if (st.st_dev, st.st_ino) in seen:
            dirs[:] = []
            continue
        seen.add((st.st_dev, st.st_ino))
        if layout.META in dirs or layout.META in files:
            out.append(Path(where) / layout.META)
        dirs[:] = [d for d in dirs if not d.startswith(".")]
    return sorted(out)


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


def _same(got, val: str) -> bool:
    """`val` as written equals the stored value, as text or as the YAML scalar it spells (false, 1.0, null)."""
    if str(got) == val:
        return True
    try:
        typed = yaml.load(val, Loader=_SAFE)
    except yaml.YAMLError:
        return False
    return type(typed) is type(got) and typed == got


def same_sweep(run: Run, val: str) -> bool:
    """`sweep=VAL` names the run's sweep: its id (meta.json sweep_id, the `sweep` column of `rlc ls`), its directory
    or that directory's name (e.g. 10-00-00-123456)."""
    sid, sdir = run.meta.get("sweep_id"), run.meta.get("sweep_dir")
    if sid is None or not val:
        return False
    if val == str(sid) or (isinstance(sdir, str) and val == Path(sdir).name):
        return True
    try:
        return isinstance(sdir, str) and Path(val).resolve() == Path(sdir)
    except (OSError, RuntimeError):
        return False


def matches(run: Run, where: list[str]) -> bool:
    """Every `key=value` of `where` holds for the run (lookup; `sweep=` as `same_sweep`; or the run was started with
    that override)."""
    for cond in where:
        key, _, val = cond.partition("=")
        if key == "sweep":
            if not same_sweep(run, val):
                return False
            continue
        got = lookup(run, key)
        if got is None or not _same(got, val):
            sel = [o for o in run.overrides if o == cond]
            if not sel:
                return False
    return True


def config_diff(a: Run, b: Run) -> list[tuple[str, object, object]]:
    fa, fb = flatten(a.config()), flatten(b.config())
    keys = sorted(set(fa) | set(fb))
    return [(k, fa.get(k, "<absent>"), fb.get(k, "<absent>")) for k in keys
            if fa.get(k, "<absent>") != fb.get(k, "<absent>") and k != "out_dir"]


METRICS = ("total_cost", "violations", "consistency_losses", "infeasible", "tube_mean", "solve_ms_median",
           "solve_ms_p95")


def _learned(summary: dict) -> dict:
    v = summary.get("learning")
    return {str(p): x for p, x in v.items() if isinstance(x, dict)} if isinstance(v, dict) else {}


def metric_deltas(a: Run, b: Run) -> list[tuple[str, object, object, object]]:
    """(metric, A, B, B - A) for the headline metrics, then per parameter p of either run (summary.json
    `learning`, each in p's own unit): `narrower[p]` (prior / final width) and `final width[p] [unit]`."""
    sa, sb = a.summary or {}, b.summary or {}
    rows = [(k, sa.get(k), sb.get(k)) for k in METRICS]
    la, lb = _learned(sa), _learned(sb)
    for p in dict.fromkeys([*la, *lb]):
        pa, pb = la.get(p, {}), lb.get(p, {})
        unit = pa.get("unit") or pb.get("unit") or "-"
        rows += [(f"narrower[{p}]", pa.get("width_ratio"), pb.get("width_ratio")),
                 (f"final width[{p}] [{unit}]", pa.get("final_width"), pb.get("final_width"))]
    out = []
    for k, va, vb in rows:
        num = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (va, vb))
        out.append((k, va, vb, (vb - va) if num else None))
    return out
