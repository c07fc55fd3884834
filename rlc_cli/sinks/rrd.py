"""The `rerun` executable and .rrd file operations that need no rerun-sdk import (cheap for `rlc --help`, `rlc view`
and the runner's resume path; `sinks/rerun.py` imports rerun-sdk at module top)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path


def rerun_binary() -> str | None:
    """The native `rerun` executable shipped in the rerun-sdk wheel (not its Python wrapper script, which would
    spawn the binary as a child that outlives a terminated wrapper)."""
    try:
        import rerun_cli
        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def merge_recordings(parts: list[Path], out: Path) -> str:
    """Merge .rrd segments (the first may lack its footer: a killed run) into `out` with the `rerun` CLI."""
    exe = rerun_binary()
    if exe is None:
        return "rerun CLI not found: segments kept"
    tmp = out.with_name(f".{out.name}.merged")
    res = subprocess.run([exe, "rrd", "merge", "--continue-on-error", *map(str, parts), "-o", str(tmp)],
                         capture_output=True, text=True, timeout=600)
    if res.returncode != 0 or not tmp.is_file():
        return f"merge failed: {res.stderr.strip()[-300:]}"
    os.replace(tmp, out)
    for p in parts:
        if p != out and p.exists():
            p.unlink()
    return "merged"


def has_gpu() -> bool:
    """A GPU the browser could render with (a DRM render node); without one WebGPU falls back to nothing useful."""
    return any(Path("/dev/dri").glob("renderD*")) if Path("/dev/dri").is_dir() else False


def web_viewer_url(port: int, grpc_port: int, renderer: str = "auto") -> str:
    """The address that opens the served web viewer on the recordings (the bare http://host:port shows Rerun's
    welcome page): `url=rerun+http://.../proxy` names the viewer's own gRPC proxy; `renderer=webgl` where no GPU
    is found (`auto`) or asked for, since WebGPU needs a GPU."""
    from urllib.parse import quote
    url = f"http://127.0.0.1:{port}/?url=" + quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    if renderer == "auto":
        renderer = "webgpu" if has_gpu() else "webgl"
    return url + ("&renderer=webgl" if renderer == "webgl" else "")
