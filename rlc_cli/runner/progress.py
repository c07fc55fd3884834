"""Feedback on a sweep: jobs done/N, running, failed and an ETA, read from the job directories' meta.json.

Every launcher (basic in-process, joblib workers, SLURM) writes each job's meta.json atomically into the sweep
directory, so one watcher thread in the `rlc run -m` process sees them all without a channel to the workers."""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

from ..core import layout

DONE = ("COMPLETED", "FAILED", "REFUSED", "INTERRUPTED", "KILLED")


def job_statuses(sweep_dir: Path) -> dict[str, str]:
    """job directory name -> meta.json status, for the jobs that have started."""
    out = {}
    for meta in Path(sweep_dir).glob(f"*/{layout.META}"):
        try:
            out[meta.parent.name] = str(json.loads(meta.read_text()).get("status", "?"))
        except (OSError, ValueError, AttributeError):
            out[meta.parent.name] = "?"  # being replaced, or damaged: counted as running
    return out


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def progress_line(statuses: dict[str, str], total: int, elapsed: float, what: str = "sweep") -> str:
    done = sum(v in DONE for v in statuses.values())
    failed = sum(v in ("FAILED", "INTERRUPTED", "KILLED") for v in statuses.values())
    running = len(statuses) - done
    eta = f", ETA {_clock(elapsed / done * (total - done))}" if 0 < done < total else ""
    return (f"rlc: {what} {done}/{total} jobs done, {running} running, {failed} failed, "
            f"{_clock(elapsed)} elapsed{eta}")


class _ClearsProgress:
    """sys.stdout / sys.stderr while a sweep's progress line is shown in a terminal: every write first erases that
    line, so a job's output (Hydra's `#0 : ...` lines, `rlc: job 0 completed ...`) starts at column 0 instead of
    running on after the progress text; the line is drawn again below it. Everything else is the wrapped stream's."""

    def __init__(self, inner, progress: SweepProgress):
        self._inner, self._progress = inner, progress

    def write(self, s: str) -> int:
        with self._progress.lock:
            self._progress.erase()
            n = self._inner.write(s)
            if s.endswith("\n"):
                self._inner.flush()
                self._progress.redraw()
            return n

    def __getattr__(self, name):  # flush, isatty, fileno, encoding, ...: the terminal's own
        return getattr(self._inner, name)


class SweepProgress:
    """A background thread printing `progress_line` to stderr whenever it changes (in a terminal: one line
    rewritten in place, erased around every other output of the sweep process: `_ClearsProgress`)."""

    def __init__(self, sweep_dir: Path, total: int, every: float = 1.0, stream=None, what: str = "sweep"):
        self.sweep_dir, self.total, self.every, self.what = Path(sweep_dir), total, every, what
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()  # allow: a text stream's own (io)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rlc-sweep-progress", daemon=True)
        self._last = None
        self._line = ""  # the progress text now on the terminal ("" when none is)
        self._drawn = ""  # the last progress text drawn (drawn again after another output erased it)
        self._saved = None
        self.lock = threading.RLock()
        self.started = time.time()

    def __enter__(self):
        if self.tty:  # the sweep's own output goes around the progress line
            self._saved = (sys.stdout, sys.stderr)
            sys.stdout, sys.stderr = _ClearsProgress(sys.stdout, self), _ClearsProgress(sys.stderr, self)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)
        if self._saved is not None:
            sys.stdout, sys.stderr = self._saved
            self._saved = None
        self._show(final=True)

    def erase(self) -> None:
        if self._line:
            self.stream.write("\r\033[2K")
            self.stream.flush()
            self._line = ""

    def redraw(self) -> None:
        if self._drawn and not self._line:
            self.stream.write(self._drawn)
            self.stream.flush()
            self._line = self._drawn

    def _show(self, final: bool = False) -> None:
        st = job_statuses(self.sweep_dir)
        counts = (len(st), sorted(st.values()))
        line = progress_line(st, self.total, time.time() - self.started, self.what)
        with self.lock:
            if self.tty:  # one line rewritten in place every tick
                self.stream.write("\r\033[2K" + line + ("\n" if final else ""))
                self._line = "" if final else line
                self._drawn = self._line
            elif counts != self._last:  # a log file: a line when a job starts or ends
                self.stream.write(line + "\n")
            self.stream.flush()
        self._last = counts

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            try:
                self._show()
            except OSError:
                pass


def run_line(what: str, done: int, total: int, elapsed: float) -> str:
    """One run's progress: steps done/N, the share, elapsed and ETA (from the mean step so far)."""
    eta = f", ETA {_clock(elapsed / done * (total - done))}" if 0 < done < total else ""
    return f"rlc: run {what} {done}/{total} steps ({100 * done // max(total, 1)} %), {_clock(elapsed)} elapsed{eta}"


class RunProgress:
    """A single run's feedback. In a terminal: a rich bar (transient). Elsewhere (a log file, CI, a pipe): one plain
    line on stderr every `every` seconds, so a short run prints nothing and a long one is never silent. `advance`
    costs a counter and a clock read."""

    def __init__(self, what: str, total: int, tty: bool, every: float = 10.0, stream=None):
        self.what, self.total, self.every, self.done = what, total, every, 0
        self.stream = stream or sys.stderr
        self.started = self._last = time.monotonic()
        self._shown = 0  # the step count of the last line written
        self._bar = None
        if tty:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn
            self._bar = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                                 TimeRemainingColumn(), transient=True)
            self._bar.start()
            self._task = self._bar.add_task(what, total=total)

    def advance(self) -> None:
        self.done += 1
        if self._bar is not None:
            self._bar.advance(self._task)
            return
        now = time.monotonic()
        if now - self._last >= self.every:
            self._last, self._shown = now, self.done
            self._write(run_line(self.what, self.done, self.total, now - self.started))

    def _write(self, line: str) -> None:
        try:
            self.stream.write(line + "\n")
            self.stream.flush()
        except (OSError, ValueError):
            pass  # a closed pipe: the run goes on

    def stop(self) -> None:
        if self._bar is not None:
            self._bar.stop()
        elif 0 < self._shown < self.done:  # it reported, but not this count: close with the final one
            self._write(run_line(self.what, self.done, self.total, time.monotonic() - self.started))
