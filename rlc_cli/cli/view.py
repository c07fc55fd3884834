"""`rlc view`: recordings opened in the Rerun viewer shipped with rerun-sdk, several runs overlaid."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from ..core import layout
from ..sinks.rrd import rerun_binary
from .common import _fail


def view(runs: Annotated[list[Path], typer.Argument(help="run directories (or .rrd files)")],
         web: Annotated[bool, typer.Option("--web", help="serve the web viewer on 127.0.0.1")] = False,
         port: Annotated[int, typer.Option(help="web viewer port")] = 9090,
         grpc_port: Annotated[int, typer.Option(help="gRPC data port")] = 9876,
         renderer: Annotated[str, typer.Option(help="web viewer renderer: auto (webgl without a GPU), webgl or "
                                                    "webgpu")] = "auto",
         separate: Annotated[bool, typer.Option("--separate", help="several runs as separate recordings (one "
                                                                    "at a time) instead of overlaid")] = False) -> None:
    """Open recordings in the Rerun viewer shipped with rerun-sdk. Several runs are overlaid on one timeline: one
    recording with each run under /run<k>, every panel showing that series of each run, named and coloured by run
    (controller / scenario / seed); `--separate` opens them as separate recordings instead. Of several runs, one
    without a usable recording is named in a warning and left out."""
    import os

    from ..analysis.runs import plain
    files, bad = [], []
    for r in runs:
        f = r if r.suffix == ".rrd" else r / layout.RECORDING
        why = _recording_problem(f)
        if why is None:
            files.append(str(f))
        else:
            bad.append(plain(why, False) if why.startswith("no recording") else f"{plain(r, False)}: {why}")
    for b in bad if files else bad[:-1]:
        typer.echo(f"rlc: warning: {b}", err=True)
    if not files:
        typer.echo(f"rlc: {bad[-1]}", err=True)
        raise typer.Exit(code=2)
    exe = rerun_binary()
    if exe is None:
        typer.echo("rlc: the `rerun` viewer binary was not found (it ships with rerun-sdk)", err=True)
        raise typer.Exit(code=1)
    if not web and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        typer.echo("rlc: no display (DISPLAY/WAYLAND_DISPLAY unset); use `rlc view ... --web` and open the URL "
                   "in a browser", err=True)
        raise typer.Exit(code=1)
    if len(files) > 1 and not separate:
        files = _overlay(files)
    if web:
        cmd = [exe, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port", str(grpc_port),
               *files]
        if renderer not in ("auto", "webgl", "webgpu"):
            _fail(f"--renderer: {renderer!r} is not one of auto, webgl, webgpu")
        from ..sinks.rrd import web_viewer_url
        typer.echo(f"web viewer: {web_viewer_url(port, grpc_port, renderer)}\n  (bound to 127.0.0.1; from "
                   f"another machine: ssh -L {port}:127.0.0.1:{port} -L {grpc_port}:127.0.0.1:{grpc_port} HOST)")
    else:
        cmd = [exe, *files]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(exe, cmd)  # become the viewer: signals (Ctrl-C, kill) reach it directly, no orphaned child


def _overlay(files: list[str]) -> list[str]:
    """The runs' recordings overlaid in one recording (sinks/rerun.py `overlay`), written to the temporary folder
    (rlc-view/overlay-<hash of the runs' paths>.rrd, rewritten on every call; the runs are not touched); each run
    named by its recording's name, else its run folder's meta.json (controller / scenario / seed), else its
    folder, and a repeated name gets its folder appended. A recording that cannot be read for it (damaged after its
    header): a warning, and the files are opened as separate recordings."""
    import hashlib
    import tempfile

    from ..sinks.rerun import overlay, read_recording_name, recording_name
    labels = []
    for f in files:
        try:
            label = read_recording_name(f)
        except Exception:  # noqa: BLE001 - unreadable: overlay() below says so
            label = None
        meta = Path(f).parent / "meta.json"
        if label is None and meta.is_file():
            m = json.loads(meta.read_text())
            if m.get("controller"):
                label = recording_name(m["controller"], m.get("scenario"), m.get("seed"))
        label = label or Path(f).parent.name
        n = sum(1 for lb in labels if lb == label or lb.startswith(f"{label} ("))
        labels.append(label if n == 0 else f"{label} ({Path(f).parent.name})")
    key = hashlib.sha1("\0".join(str(Path(f).resolve()) for f in files).encode()).hexdigest()[:12]
    out = Path(tempfile.gettempdir()) / "rlc-view" / f"overlay-{key}.rrd"
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        prefixes = overlay(files, labels, out)
    except Exception as e:  # noqa: BLE001 - any reader error: the viewer may still open the files one by one
        typer.echo(f"rlc: warning: the runs could not be overlaid ({str(e).splitlines()[0] if str(e) else e!r}); "
                   "opening them as separate recordings", err=True)
        return files
    for label, pre in prefixes.items():
        typer.echo(f"{pre}: {label}")
    return [str(out)]


def _recording_problem(f: Path) -> str | None:
    """Why `f` is no Rerun recording the viewer can open (None: it is one)."""
    if not f.is_file():
        return f"no recording at {f}"
    try:
        with open(f, "rb") as fh:
            head = fh.read(4)
    except OSError as e:
        return f"{f.name} is damaged: {e.strerror or e}"
    if not head:
        return f"{f.name} is damaged: empty file"
    if not head.startswith(b"RRF"):  # every .rrd file starts with the magic RRF<version>
        return f"{f.name} is damaged: not a Rerun recording (starts with {head!r})"
    return None
