"""Every value is checked before anything runs (issue 18): inf, -inf, nan and booleans in every float/int field of
every config group are refused with the field named; the checks that needed the built plant (the LMS gain bound,
`logging.tube_states`) run in preflight; the CLI's own options are checked; and a fuzz of `rlc run` over the real
config keys with hostile values never ends in a traceback: exit 0 with a COMPLETED run, or exit 2 with a named
error and nothing written."""

from __future__ import annotations

import contextlib
import copy
import json
import math
import shutil
import tempfile
import typing
from functools import cache
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from test_configs import ROOT, companions, options, section
from typer.testing import CliRunner

from rlc_cli import registry
from rlc_cli.cli import app
from rlc_cli.compose import compose_data, hydra_context
from rlc_cli.config import ConfigError, ExperimentCfg, LoggingCfg, RunnerCfg, validate

HOSTILE = (math.inf, -math.inf, math.nan, True)
GROUP_MODELS = {"runner": RunnerCfg, "logging": LoggingCfg, "experiment": ExperimentCfg}


def invoke(*args, **kw):
    return CliRunner().invoke(app, [str(a) for a in args], **kw)


@cache
def base() -> dict:
    """The default job config, composed once (every option's section is swapped into it)."""
    with hydra_context():
        return compose_data([])


def _model(group: str, sec: dict) -> BaseModel:
    cls = GROUP_MODELS.get(group) or registry.builtins(group)[sec["name"]].config
    return cls.model_validate(sec)


def _is_number(tp) -> bool:
    return tp in (int, float)


def _holds_number(tp) -> bool:
    """The annotation takes ints or floats somewhere (a scalar, a list, a tuple, an optional), or Any."""
    if tp is typing.Any or _is_number(tp):
        return True
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return False
    return any(_holds_number(a) for a in typing.get_args(tp) if not isinstance(a, (str, int, float)))


def _build(tp, h):
    """A value of annotation `tp` whose first number is `h` (for a field that is None or has no numbers now)."""
    if tp is typing.Any or _is_number(tp):
        return h
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Annotated:
        return _build(args[0], h)
    if origin in (list, tuple):
        inner = [a for a in args if a is not Ellipsis]
        return [_build(a, h) if _holds_number(a) else None for a in inner[:1 if origin is list else None]]
    return _build(next(a for a in args if _holds_number(a)), h)  # Union / Optional: the numeric member


def _first_number(v, h):
    """`v` (lists for tuples) with its first non-bool number replaced by `h`, or None if it holds none."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return h
    if isinstance(v, (list, tuple)):
        for i, x in enumerate(v):
            new = _first_number(x, h)
            if new is not None:
                return [*v[:i], new, *v[i + 1:]]
    return None


def _fields(model: BaseModel, prefix=()) -> list[tuple[tuple[str, ...], object, object]]:
    """(path, annotation, current value) of every field that takes numbers, nested configs included."""
    out = []
    for name, f in type(model).model_fields.items():
        value = getattr(model, name)
        path = (*prefix, f.alias or name)
        if isinstance(value, BaseModel):
            out += _fields(value, path)
        elif _holds_number(f.annotation) and not isinstance(value, bool):
            out.append((path, f.annotation, value))
    return out


@cache
def table() -> list[tuple[str, str, tuple[str, ...], object, object]]:
    """(group, option, field path, annotation, value) for every float/int field of every option, plus `seed`."""
    rows = [("seed", "", (), int, 0)]
    for group, option in options():
        for path, ann, value in _fields(_model(group, section(group, option))):
            rows.append((group, option, path, ann, value))
    return rows


def hostile_value(ann, value, h):
    if isinstance(value, (list, tuple)):
        new = _first_number(value, h)
        if new is not None:
            return new
    return _build(ann, h)


def _inject(group: str, option: str, path: tuple[str, ...], v) -> dict:
    data = copy.deepcopy(base())
    if group == "seed":
        data["seed"] = v
        return data
    node = data[group] = copy.deepcopy(section(group, option))
    for p in path[:-1]:
        if not isinstance(node.get(p), dict):
            node[p] = {}
        node = node[p]
    node[path[-1]] = v
    return data


def _dotted(group, path) -> str:
    return ".".join([group, *path]) if path else group


def _names(msg: str, field: str) -> bool:
    """An error line of the message starts with the field (or an element of it: field.0)."""
    return any(ln.strip().startswith((f"{field}:", f"{field}.")) for ln in msg.splitlines())


def _hydra(v) -> str:
    """The override text of a value."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_hydra(x) for x in v) + "]"
    return "null" if v is None else repr(v) if isinstance(v, str) else str(v)


# ------------------------------------------------------------------------------ every float/int field
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(row=st.sampled_from(range(len(table()))), h=st.sampled_from(HOSTILE))
def test_nonfinite_or_bool_in_any_number_field_is_refused_and_named(row, h):
    group, option, path, ann, value = table()[row]
    with pytest.raises(ConfigError) as e:
        validate(_inject(group, option, path, hostile_value(ann, value, h)))
    assert _names(str(e.value), _dotted(group, path)), (group, option, path, h, str(e.value))


def test_the_table_covers_every_group_and_the_nested_configs():
    groups = {g for g, *_ in table()}
    assert groups == {"plant", "uncertainty", "controller", "scenario", "runner", "logging", "experiment", "seed"}
    fields = {_dotted(g, p) for g, _, p, _, _ in table()}
    for f in ("plant.dt", "plant.z_max", "plant.thrust_max", "controller.R", "controller.horizon",
              "controller.solver.eps", "uncertainty.lms.mu", "uncertainty.prior.lower", "runner.steps"):
        assert f in fields, f
    # every hostile value is refused, not only the drawn ones, for the fields the issue names
    for g, o, p, ann, v in table():
        if _dotted(g, p) in ("plant.dt", "controller.R", "controller.horizon") and o in ("quadrotor_altitude",
                                                                                     "lambda_tube"):
            for h in HOSTILE:
                with pytest.raises(ConfigError):
                    validate(_inject(g, o, p, hostile_value(ann, v, h)))


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(row=st.sampled_from(range(len(table()))), h=st.sampled_from(HOSTILE))
@example(row=0, h=True)  # seed=true ran seed 1
def test_cli_refuses_them_with_exit_2_and_writes_nothing(row, h):
    group, option, path, ann, value = table()[row]
    field = _dotted(group, path)
    ovr = [] if group == "seed" else companions(group, option)
    with tempfile.TemporaryDirectory() as d, contextlib.chdir(d):
        r = invoke("run", *ovr, f"++{field}={_hydra(hostile_value(ann, value, h))}")
        assert r.exit_code == 2, (field, r.output)
        assert _names(r.output, field), (field, r.output)
        assert not any(Path(d).iterdir()), list(Path(d).iterdir())


@pytest.mark.parametrize("override,field", [("plant.dt=inf", "plant.dt"), ("plant.z_max=inf", "plant.z_max"),
                                            ("plant.thrust_max=inf", "plant.thrust_max"),
                                            ("controller.R=[inf]", "controller.R"),
                                            ("controller.horizon=true", "controller.horizon"),
                                            ("controller.horizon=20.0", "controller.horizon"),
                                            ("plant.dt=true", "plant.dt"), ("plant.dt='0.1'", "plant.dt")])
def test_the_issues_values_exit_2(tmp_path, monkeypatch, override, field):
    monkeypatch.chdir(tmp_path)
    r = invoke("run", override)
    assert r.exit_code == 2 and _names(r.output, field), r.output
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------------------ preflight
@pytest.mark.parametrize("override,named", [
    ("plant.dt=1e308", "plant: building the plant failed (OverflowError"),  # dt^2 overflows in W
    ("plant.thrust_max=1e308", "plant: sup ||D(x,u)||^2 over the state and input box is not finite"),  # LMS mu = 0
])
def test_finite_settings_that_overflow_are_named_before_the_run(tmp_path, monkeypatch, override, named):
    monkeypatch.chdir(tmp_path)
    r = invoke("run", override, "runner.steps=2", "logging=minimal")
    assert r.exit_code == 2, r.output
    assert named in r.output and "Traceback" not in r.output, r.output
    assert not any(tmp_path.iterdir())


def test_lms_gain_bound_is_checked_before_anything_is_written(tmp_path, monkeypatch):
    from rlc_cli.compose import compose_config
    from rlc_cli.runner import preflight
    monkeypatch.chdir(tmp_path)
    r = invoke("run", "uncertainty.lms.mu=1e9", "runner.steps=2", "logging=minimal")
    assert r.exit_code == 2, r.output
    assert "uncertainty.lms.mu" in r.output and "Lemma-4" in r.output
    assert not any(tmp_path.iterdir())
    # the bound itself: 1/sup ||D||^2 over the altitude plant's state and input box is 244.45; 240 keeps it
    cache = f"runner.cache_dir={tmp_path / 'c'}"
    assert preflight(compose_config([cache, "uncertainty.lms.mu=240.0"]), {}) == []
    with pytest.raises(ConfigError, match="uncertainty.lms.mu: .* 1/sup\\|\\|D\\|\\|\\^2 = 244.4"):
        preflight(compose_config([cache, "uncertainty.lms.mu=250.0"]), {})
    warn = preflight(compose_config([cache, "uncertainty.lms.mu=250.0", "uncertainty.lms.policy=warn"]), {})
    assert any(w.startswith("uncertainty.lms.mu:") for w in warn), warn


@pytest.mark.parametrize("states,why", [("[z,q]", "'q' is not a state"), ("[z,z]", "two different states")])
def test_tube_states_must_name_two_states_of_the_plant(tmp_path, monkeypatch, states, why):
    monkeypatch.chdir(tmp_path)
    r = invoke("run", f"logging.tube_states={states}", "runner.steps=2")
    assert r.exit_code == 2, r.output
    assert "logging.tube_states" in r.output and why in r.output, r.output
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------------------ the CLI's options
def test_config_path_is_validated_like_the_builtin_conf(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copytree(ROOT / "conf", tmp_path / "myconf")
    r = invoke("run", "--config-path", "myconf", "controller.horizon=0")
    assert r.exit_code == 2 and "controller.horizon" in r.output, r.output
    r = invoke("run", "--config-path=missing", "runner.steps=2")
    assert r.exit_code == 2 and "--config-path" in r.output and "missing" in r.output, r.output
    r = invoke("run", "--config-name", "other")
    assert r.exit_code == 2 and "--config-name" in r.output, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["myconf"]


def test_new_with_dir_dot_writes_nothing_above_it(tmp_path, monkeypatch):
    pkg = tmp_path / "proj" / "my_pkg"
    pkg.mkdir(parents=True)
    monkeypatch.chdir(pkg)
    r = invoke("new", "controller", "foo", "--dir", ".")
    assert r.exit_code == 0, r.output
    assert not (tmp_path / "proj" / "pyproject.toml").exists()
    assert (pkg / "foo.py").is_file() and (pkg / "conf" / "controller" / "my_pkg" / "foo.yaml").is_file()
    assert "no pyproject.toml written" in r.output and "pip install" not in r.output
    monkeypatch.chdir(tmp_path / "proj")  # from above the package it is written beside it, as before
    r = invoke("new", "plant", "bar", "--dir", "my_pkg")
    assert r.exit_code == 0 and (tmp_path / "proj" / "pyproject.toml").is_file(), r.output


@pytest.fixture
def run_dir(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "meta.json").write_text(json.dumps({"status": "COMPLETED", "tags": ["keep"]}))
    return d


@pytest.mark.parametrize("args,named", [(["--status", "BOGUS"], "--status"), (["--status", ""], "--status"),
                                        (["--where", "controller"], "--where"), (["--where", "=x"], "--where")])
def test_ls_refuses_options_that_would_match_nothing(run_dir, args, named):
    r = invoke("ls", run_dir.parent, *args)
    assert r.exit_code == 2 and named in r.output and "expected" in r.output, r.output


@pytest.mark.parametrize("bad", ["", "  ", "a\nb", "a\tb", "\x1b[31mred", "a,b", "x\u2028y"])
def test_tag_refuses_blank_and_control_characters(run_dir, bad):
    before = (run_dir / "meta.json").read_text()
    r = invoke("tag", run_dir, "ok", bad)
    assert r.exit_code == 2 and "tag" in r.output, r.output
    assert (run_dir / "meta.json").read_text() == before
    assert invoke("tag", run_dir, "fine-tag").exit_code == 0
    assert json.loads((run_dir / "meta.json").read_text())["tags"] == ["fine-tag", "keep"]


def test_rlc_config_path_to_a_missing_directory_is_named(tmp_path):
    missing = tmp_path / "no_such_conf"
    r = invoke("list", "--plain", env={"RLC_CONFIG_PATH": str(missing)})
    assert r.exit_code == 0
    assert "warning" in r.output and str(missing) in r.output and "RLC_CONFIG_PATH" in r.output


@pytest.mark.parametrize("args,named", [
    (["plot", ".", "-o", "fig.xyz"], "--out"),
    (["plot", ".", "-o", "fig"], "--out"),
    (["compare", ".", "-o", "/missing/dir/x.md"], "--out"),
    (["compare", ".", "-o", "."], "--out"),
    (["bench", "--horizon", "0"], "--horizon"),
    (["bench", "--horizon", "501"], "--horizon"),
    (["bench", "--steps", "-5"], "--steps"),
    (["bench", "--seed", "-1"], "--seed"),
])
def test_cli_options_are_named_errors(tmp_path, monkeypatch, args, named):
    monkeypatch.chdir(tmp_path)
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    assert named in r.output and "Traceback" not in r.output, r.output
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------------------ fuzz
def _leaves(d: dict, prefix=()) -> list[str]:
    out = []
    for k, v in d.items():
        out += _leaves(v, (*prefix, k)) if isinstance(v, dict) and v else [".".join((*prefix, k))]
    return out


KEYS = sorted(_leaves(base()))
HOSTILE_TEXT = ["inf", "-inf", "nan", "true", "false", "null", "''", "abc", "-1", "0", "1.5", "1e308", "-1e308",
                "9223372036854775808", "[]", "[inf]", "[[nan]]", "[true,false]", "[z,z]", "'\\x1b[31m'", "???",
                "${oc.env:RLC_TEST_NO_SUCH_VARIABLE}", "{a: 1}", "ü"]
SHARED_CACHE = tempfile.mkdtemp(prefix="rlc-fuzz-cache-")


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ovr=st.lists(st.tuples(st.sampled_from(KEYS), st.sampled_from(HOSTILE_TEXT)), min_size=1, max_size=2))
@example(ovr=[("plant.dt", "inf")])  # a traceback (and a written run dir) before the checks
@example(ovr=[("logging.tube_states", "[z,q]")])
def test_fuzz_run_never_tracebacks_and_writes_only_completed_runs(ovr):
    assert len(KEYS) > 50 and "controller.horizon" in KEYS
    args = [f"{k}={v}" for k, v in ovr]
    with tempfile.TemporaryDirectory() as d, contextlib.chdir(d):
        run = Path(d) / "run"
        r = invoke("run", "runner.steps=2", "logging=minimal", "logging.print_summary=false",
                   f"runner.cache_dir={SHARED_CACHE}", f"hydra.run.dir={run}", *args)
        assert r.exception is None or isinstance(r.exception, SystemExit), (args, repr(r.exception))
        assert "Traceback" not in r.output and "HYDRA_FULL_ERROR" not in r.output, (args, r.output)
        if r.exit_code == 0:
            assert json.loads((run / "meta.json").read_text())["status"] == "COMPLETED", args
            return
        assert r.exit_code == 2, (args, r.exit_code, r.output)
        assert r.output.startswith("rlc:") or "\nrlc:" in r.output, (args, r.output)
        # the key, or its group where the failure is the built plant's (preflight: "plant: ... overflowed")
        assert any(k in r.output or _names(r.output, k.split(".")[0]) for k, _ in ovr), (args, r.output)
        assert not any(Path(d).iterdir()), (args, list(Path(d).iterdir()))
