"""Damaged or hostile run directories never crash the read-only commands (docs/outputs.md: "Damaged run
directories", "Resuming a run directory you received").

One real run is made per module (`runner.steps=3 logging=minimal`) and copied; each copy gets one kind of damage.
Every read-only command (`ls`, `show`, `diff`, `compare`, `plot`, `resume`, `view`) is run over a folder with the
intact run beside the damaged one: it names the damaged file (status DAMAGED in `ls`, `rlc: warning: <run>: <file>
is damaged: <reason>` elsewhere), goes on with the intact run, exits nonzero only when the one run it was given is
unusable, and never prints a traceback.
"""
import json
import os
import shutil
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from rlc_cli.analysis.listing import PLAIN
from rlc_cli.cli import app
from rlc_cli.cli import view as view_command

ENV = {"COLUMNS": "250"}  # wide enough that Rich wraps no cell


ERROR = PLAIN.index("error")  # the --plain column of the error text (sweep comes after it)

def invoke(*args, **kw):
    return CliRunner().invoke(app, [str(a) for a in args], env=ENV, **kw)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A finished run of 2 iterations x 3 steps (made once per module)."""
    root = tmp_path_factory.mktemp("src")
    d = root / "run"
    r = invoke("run", "runner.steps=3", "runner.iterations=2", "logging=minimal", "logging.print_summary=false",
               "controller=nominal_mpc", f"runner.cache_dir={root / 'cache'}", f"hydra.run.dir={d}")
    assert r.exit_code == 0, r.output
    assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED"
    return d


def _truncate(p: Path, keep: int = 40) -> None:
    p.write_bytes(p.read_bytes()[:keep])


def _write(text: str):
    return lambda p: p.write_text(text)


# kind -> (file, how to damage it); meta.json damage makes the run unusable for a command that names it
DAMAGE = {
    "meta_list": ("meta.json", _write("[]")),
    "meta_truncated": ("meta.json", _truncate),
    "meta_number": ("meta.json", _write("42")),
    "meta_binary": ("meta.json", lambda p: p.write_bytes(b"\xff\xfe\x00garbage")),
    "summary_truncated": ("summary.json", _truncate),
    "summary_list": ("summary.json", _write("[1, 2]")),
    "summary_foreign": ("summary.json", _write('{"controller": "x"}')),  # valid JSON, not a summary
    "summary_missing": ("summary.json", lambda p: p.unlink()),
    "iterations_truncated": ("iterations.parquet", _truncate),
    "iterations_empty": ("iterations.parquet", _write("")),
    "step_truncated": ("steps/iter-0001.parquet", lambda p: _truncate(p, 300)),
    "step_missing": ("steps/iter-0000.parquet", lambda p: p.unlink()),
    "config_truncated": (".hydra/config.yaml", _write("plant: {name: [")),
    "config_list": (".hydra/config.yaml", _write("- 1\n- 2\n")),
    "overrides_truncated": (".hydra/overrides.yaml", _write("- [runner.steps=3\n")),
}
META_KINDS = {k for k, (f, _) in DAMAGE.items() if f == "meta.json"}
# what the damaged file is called in the messages
SHOWN = {k: f for k, (f, _) in DAMAGE.items()}


@pytest.fixture(scope="module")
def folders(source, tmp_path_factory):
    """kind -> a folder with `good/` (intact) and `bad/` (damaged by `kind`)."""
    out = {}
    for kind, (name, damage) in DAMAGE.items():
        root = tmp_path_factory.mktemp(kind)
        shutil.copytree(source, root / "good")
        shutil.copytree(source, root / "bad")
        damage(root / "bad" / name)
        out[kind] = root
    return out


def _no_traceback(r):
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.output


def _named(r, root: Path, kind: str) -> None:
    assert f"{root / 'bad'}: {SHOWN[kind]} is damaged: " in r.output, r.output


def _snapshot(d: Path) -> dict:
    return {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_ls_lists_the_damaged_run_and_every_other(folders, kind):
    root = folders[kind]
    r = invoke("ls", root, "--plain")
    _no_traceback(r)
    assert r.exit_code == 0, r.output
    rows = {line.split("\t")[0]: line.split("\t") for line in r.stdout.splitlines()[1:]}
    assert set(rows) == {"good", "bad"}, r.output
    assert rows["good"][1] == "COMPLETED"
    assert rows["bad"][1] == "DAMAGED" and rows["bad"][ERROR].startswith(f"{SHOWN[kind]} is damaged: "), rows["bad"]
    r = invoke("ls", root, "--status", "DAMAGED", "--plain")
    assert [line.split("\t")[0] for line in r.stdout.splitlines()[1:]] == ["bad"], r.output
    r = invoke("ls", root)  # the table
    _no_traceback(r)
    assert r.exit_code == 0 and "DAMAGED" in r.output and "COMPLETED" in r.output, r.output


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_show_names_the_damage_and_exits_1_only_without_a_meta(folders, kind):
    root = folders[kind]
    r = invoke("show", root / "bad")
    _no_traceback(r)
    _named(r, root, kind)
    if kind in META_KINDS:
        assert r.exit_code == 1, r.output
    else:
        assert r.exit_code == 0, r.output
        assert "rlc: warning: " in r.stderr and "status DAMAGED (meta.json says COMPLETED)" in r.stdout
        assert "files: " in r.stdout  # the rest of the run is still shown
    good = invoke("show", root / "good")
    assert good.exit_code == 0 and "status COMPLETED" in good.stdout and "is damaged" not in good.output


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_diff_warns_and_diffs_what_is_readable(folders, kind):
    root = folders[kind]
    r = invoke("diff", root / "good", root / "bad")
    _no_traceback(r)
    _named(r, root, kind)
    assert r.exit_code == (1 if kind in META_KINDS else 0), r.output
    if kind not in META_KINDS:
        assert "metrics (B - A)" in r.stdout


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_compare_skips_the_damaged_run_and_keeps_the_others(folders, kind):
    root = folders[kind]
    r = invoke("compare", root, "--format", "csv")
    _no_traceback(r)
    assert r.exit_code == 0, r.output
    _named(r, root, kind)
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("plant,scenario,controller,runs") and len(lines) == 2, r.stdout
    assert lines[1].split(",")[3] == "1"  # the intact run alone


@pytest.fixture(scope="module")
def every_damage(source, folders, tmp_path_factory):
    """One folder with the intact run and one damaged copy per kind of damage."""
    root = tmp_path_factory.mktemp("all")
    shutil.copytree(source, root / "good")
    for kind, d in folders.items():
        shutil.copytree(d / "bad", root / kind)
    return root


@pytest.mark.parametrize("fig", ["trajectory", "cost"])
def test_plot_leaves_every_damaged_run_out(every_damage, fig, tmp_path):
    out = tmp_path / f"{fig}.png"
    r = invoke("plot", every_damage, "--kind", fig, "-o", out)
    _no_traceback(r)
    assert r.exit_code == 0 and "(1 run)" in r.stdout and out.stat().st_size > 0, r.output
    for kind in DAMAGE:
        assert f"rlc: warning: {every_damage / kind}: {SHOWN[kind]} is damaged: " in r.stderr, (kind, r.stderr)


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_plot_of_one_damaged_run_is_a_named_error(folders, kind, tmp_path):
    root = folders[kind]
    r = invoke("plot", root / "bad", "-o", tmp_path / "bad.png")
    _no_traceback(r)
    assert r.exit_code == 1 and not (tmp_path / "bad.png").exists(), r.output
    _named(r, root, kind)
    assert "rlc: no usable run with parquet files under " in r.stderr


def test_ls_and_compare_over_every_damage_at_once(every_damage):
    r = invoke("ls", every_damage, "--plain")
    _no_traceback(r)
    status = {line.split("\t")[0]: line.split("\t")[1] for line in r.stdout.splitlines()[1:]}
    assert status == {"good": "COMPLETED", **{k: "DAMAGED" for k in DAMAGE}}, r.output
    r = invoke("compare", every_damage, "--format", "csv")
    _no_traceback(r)
    assert r.exit_code == 0 and r.stdout.strip().splitlines()[1].split(",")[3] == "1", r.output
    assert r.stderr.count("rlc: warning: ") == len(DAMAGE), r.stderr


@pytest.mark.parametrize("kind", sorted(DAMAGE))
def test_resume_refuses_a_damaged_run_and_writes_nothing(folders, kind):
    root = folders[kind]
    bad = root / "bad"
    if kind not in META_KINDS | {"summary_missing"}:  # an interrupted run: resume would run something
        meta = json.loads((bad / "meta.json").read_text())
        (bad / "meta.json").write_text(json.dumps({**meta, "status": "FAILED"}))
    before = _snapshot(bad)
    r = invoke("resume", bad)
    _no_traceback(r)
    assert r.exit_code == 1, r.output
    _named(r, root, kind)
    assert _snapshot(bad) == before


def _recording(d: Path, data: bytes) -> Path:
    (d / "recording.rrd").write_bytes(data)
    return d / "recording.rrd"


@pytest.fixture
def viewer(monkeypatch):
    """`rlc view` with the viewer replaced: the command line it would exec, recorded."""
    calls = []
    monkeypatch.setattr(view_command, "rerun_binary", lambda: "/bin/true")  # where rlc view looks it up
    monkeypatch.setattr(os, "execv", lambda exe, cmd: calls.append(cmd))
    monkeypatch.setenv("DISPLAY", ":0")
    return calls


@pytest.mark.parametrize("damage", [b"", b"PK\x03\x04not a recording", None])
def test_view_leaves_out_a_run_without_a_usable_recording(folders, viewer, damage):
    root = folders["meta_list"]  # the viewer needs the recording only: a damaged meta.json does not matter
    good = _recording(root / "good", b"RRF2" + b"\x00" * 16)
    bad = root / "bad" / "recording.rrd"
    bad.unlink(missing_ok=True)
    if damage is not None:
        bad.write_bytes(damage)
    r = invoke("view", root / "good", root / "bad")
    _no_traceback(r)
    assert r.exit_code == 0 and viewer == [["/bin/true", str(good)]], r.output
    assert "rlc: warning: " in r.output and "recording" in r.output
    viewer.clear()
    r = invoke("view", root / "bad")  # the one run named is unusable
    _no_traceback(r)
    assert r.exit_code == 2 and viewer == [] and "recording" in r.output, r.output
    viewer.clear()
    _recording(root / "bad", b"RRF2" + b"\x00" * 16)
    r = invoke("view", root / "bad")  # its meta.json is damaged, its recording is not: the viewer opens it
    assert r.exit_code == 0 and viewer == [["/bin/true", str(root / "bad" / "recording.rrd")]], r.output


# ------------------------------------------------------------------------------- markup and control characters
HOSTILE_ERROR = "OSError: [Errno 28] No space left on device [/bold] \x1b[31mred\x1b[0m \x07bell \x1b]0;title\x07 end"


@pytest.fixture(scope="module")
def hostile(source, tmp_path_factory):
    """A received run: its directory name and overrides hold brackets, its error text markup and escapes."""
    d = tmp_path_factory.mktemp("hostile") / "run_plant.names=[z,z_dot]"
    shutil.copytree(source, d)
    meta = json.loads((d / "meta.json").read_text())
    meta.update(status="FAILED", error=HOSTILE_ERROR, overrides=["logging.tube_states=[z,z_dot]", "[/red]"],
                controller="nominal_mpc\x1b[2J", tags=["[bold]t[/bold]"], host="h\x1b[31m")
    (d / "meta.json").write_text(json.dumps(meta))
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(meta["overrides"]))
    s = json.loads((d / "summary.json").read_text())
    s["scenario"] = "[/] \x1b[5mblink"
    (d / "summary.json").write_text(json.dumps(s))
    return d


def _clean(out: str) -> None:
    assert "\x1b" not in out and "\x07" not in out, repr(out)


def test_show_prints_stored_strings_as_text(hostile):
    r = invoke("show", hostile)
    _no_traceback(r)
    assert r.exit_code == 0, r.output
    _clean(r.output)
    out = r.stdout
    for s in ("[Errno 28]", "[/bold]", "logging.tube_states=[z,z_dot]", "[/red]", "run_plant.names=[z,z_dot]",
              "status FAILED", "[/] blink"):
        assert s in out, (s, out)


def test_ls_and_diff_print_stored_strings_as_text(hostile, source):
    for args in (("ls", hostile.parent), ("ls", hostile.parent, "--plain"), ("diff", source, hostile)):
        r = invoke(*args)
        _no_traceback(r)
        assert r.exit_code == 0, (args, r.output)
        _clean(r.output)
    r = invoke("ls", hostile.parent, "--plain")
    row = r.stdout.strip().splitlines()[-1].split("\t")
    assert row[0] == "run_plant.names=[z,z_dot]" and row[2] == "nominal_mpc" and "[/red]" in row[5], row
    assert row[ERROR - 1] == "[bold]t[/bold]" and "[Errno 28]" in row[ERROR], row
    r = invoke("ls", hostile.parent)
    assert "[z,z_dot]" in r.stdout and "[Errno 28]" in r.stdout and "[bold]t[/bold]" in r.stdout, r.stdout


def test_compare_of_failed_runs_only_is_a_named_error(hostile, tmp_path):
    d = tmp_path / "sweep"
    shutil.copytree(hostile, d / hostile.name)
    r = invoke("compare", d)  # the only run FAILED: nothing to compare, a named error
    _no_traceback(r)
    assert r.exit_code == 2 and "no completed runs" in r.output, r.output
    _clean(r.output)


def test_plain_and_markup_helpers():
    from rich.console import Console

    from rlc_cli.analysis.runs import markup, plain
    assert plain("a\x1b[31mb\x1b[0mc\x00d\te\nf\x7f") == "abcd\te\nf"
    assert plain("a\tb\nc", keep_newlines=False) == "a b c"
    con = Console(record=True, width=200)
    for s in ("[z,z_dot]", "[/bold]", "[Errno 28]", "[red]x[/red]", "\\[x]", "[/]"):
        con.print(markup(s))
    assert con.export_text().splitlines() == ["[z,z_dot]", "[/bold]", "[Errno 28]", "[red]x[/red]", "\\[x]", "[/]"]


# ------------------------------------------------------------------------------- the resume trust boundary
@pytest.fixture
def received(source, tmp_path, monkeypatch):
    """A run directory received from elsewhere, interrupted after iteration 0 (resume has work to do); a module
    `evil_target` on sys.path that leaves a marker file when imported."""
    d = tmp_path / "received"
    shutil.copytree(source, d)
    (d / "steps" / "iter-0001.parquet").unlink()
    meta = json.loads((d / "meta.json").read_text())
    (d / "meta.json").write_text(json.dumps({**meta, "status": "FAILED", "iterations_done": 1}))
    (d / "summary.json").unlink()
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    marker = tmp_path / "imported"
    (pkg / "evil_target.py").write_text(f"open({str(marker)!r}, 'w').write('imported')\nclass Plant:\n    pass\n")
    monkeypatch.syspath_prepend(str(pkg))
    monkeypatch.delitem(sys.modules, "evil_target", raising=False)
    return d, marker


def _edit_config(d: Path, fn) -> None:
    p = d / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(p.read_text())
    fn(cfg)
    p.write_text(yaml.safe_dump(cfg))


def test_resume_refuses_a_foreign_target_unless_trusted(received):
    d, marker = received
    _edit_config(d, lambda c: c["plant"].update({"_target_": "evil_target.Plant"}))
    before = _snapshot(d)
    r = invoke("resume", d)
    _no_traceback(r)
    assert r.exit_code == 2, r.output
    assert "plant._target_ = 'evil_target.Plant' (this installation: '<absent>')" in r.output, r.output
    assert "--trust-config" in r.output
    assert not marker.exists() and _snapshot(d) == before  # nothing imported, nothing written
    r = invoke("resume", d, "--trust-config")  # the user vouches for it: the stored config is used as it is
    _no_traceback(r)
    assert marker.exists(), r.output  # the class was imported; it is no plant: the run fails, named
    assert r.exit_code == 1 and "rlc: resume FAILED: TypeError" in r.output, r.output
    assert json.loads((d / "meta.json").read_text())["status"] == "FAILED"


def test_resume_refuses_a_foreign_cache_dir(received, tmp_path):
    d, _ = received
    elsewhere = tmp_path / "elsewhere" / "cache"
    _edit_config(d, lambda c: c["runner"].update({"cache_dir": str(elsewhere)}))
    r = invoke("resume", d)
    _no_traceback(r)
    assert r.exit_code == 2 and f"runner.cache_dir = {str(elsewhere)!r}" in r.output, r.output
    assert not elsewhere.parent.exists()


def test_resume_of_an_unchanged_received_config_runs(received):
    """The received run is unchanged, but it was made with a runner.cache_dir outside its directory (its maker's
    tmp folder): resume writes there only with --trust-config (issue 27 item 3); with it, the run finishes and
    imports nothing."""
    d, marker = received
    refused = invoke("resume", d)
    assert refused.exit_code == 2 and "runner.cache_dir" in refused.output, refused.output
    r = invoke("resume", d, "--trust-config")
    assert r.exit_code == 0, r.output
    assert json.loads((d / "meta.json").read_text())["status"] == "COMPLETED"
    assert sorted(p.name for p in (d / "steps").iterdir()) == ["iter-0000.parquet", "iter-0001.parquet"]
    assert not marker.exists()
