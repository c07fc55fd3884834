"""Which YAML keys of the built-in config options only repeat the pydantic default (a report; it changes nothing).

For every option of conf/<group>/ (plant, uncertainty, controller, scenario, runner, logging, experiment) the YAML is
validated by the model class of its section (found by composing the option with its companions, as
tests/test_configs.py does, so it works however rlc_cli/config.py builds its models), and each key is sorted into
  redundant:   the validated value equals the field's default (the key could be dropped from the YAML),
  intentional: it differs from the default,
  required:    the field has no default (the YAML must give it).
`name`, `_target_` and `description` are identity, not settings, and are not counted. Nested models (`solver:`) are
compared key by key (`solver.eps`). An experiment's own node is `experiment:`; the other values it sets are
overrides of the options it selects and are reported against those options' composed values.

    .venv/bin/python tools/yaml_defaults.py            # counts per file, then the keys
    .venv/bin/python tools/yaml_defaults.py --counts   # counts only
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from pydantic import BaseModel  # noqa: E402

from test_configs import compose, load_yaml, options, section  # noqa: E402

IDENTITY = {"name", "_target_", "description", "defaults"}


def norm(v):
    """A comparable plain value: models as dicts, tuples and arrays as lists."""
    import numpy as np
    if isinstance(v, BaseModel):
        return {k: norm(x) for k, x in v.model_dump().items()}
    if isinstance(v, np.ndarray):
        return norm(v.tolist())
    if isinstance(v, (list, tuple)):
        return [norm(x) for x in v]
    if isinstance(v, dict):
        return {k: norm(x) for k, x in v.items()}
    return v


def classify(model: type[BaseModel], raw: dict, inst: BaseModel | None = None, base: BaseModel | None = None,
             prefix: str = "") -> dict[str, list[str]]:
    """{redundant, intentional, required, unknown}: the keys of `raw` against `model`'s field defaults (for a nested
    model: against the parent's default instance `base`)."""
    out = {"redundant": [], "intentional": [], "required": [], "unknown": []}
    inst = model.model_validate(raw) if inst is None else inst
    by_key = {(f.alias or n): n for n, f in model.model_fields.items()}
    for key, value in raw.items():
        if not prefix and key in IDENTITY:
            continue
        name = by_key.get(key)
        if name is None:
            out["unknown"].append(prefix + key)
            continue
        field = model.model_fields[name]
        if base is None and field.is_required():
            out["required"].append(prefix + key)
            continue
        default = field.get_default(call_default_factory=True) if base is None else getattr(base, name)
        got = getattr(inst, name)
        if isinstance(value, dict) and isinstance(default, BaseModel) and type(got) is type(default):
            sub = classify(type(got), value, inst=got, base=default, prefix=f"{prefix}{key}.")
            for k in out:
                out[k] += sub[k]
            continue
        out["redundant" if norm(got) == norm(default) else "intentional"].append(prefix + key)
    return out


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def experiment_overrides(option: str) -> dict[str, list[str]]:
    """An experiment's values for other groups, against what its selected options compose to without them."""
    from rlc_cli.compose import compose_data, hydra_context
    raw = load_yaml("experiment", option)
    picks = []
    for entry in raw.get("defaults", []):
        if isinstance(entry, dict):
            (key, value), = entry.items()
            picks.append(f"{key.removeprefix('override').strip().strip('/')}={value}")
    with hydra_context():
        base = _flat(compose_data(picks))
    out = {"redundant": [], "intentional": []}
    for key, value in _flat({k: v for k, v in raw.items() if k not in ("defaults", "experiment")}).items():
        out["redundant" if base.get(key, object()) == value else "intentional"].append(key)
    return out


def report() -> list[tuple[str, dict[str, list[str]]]]:
    from rlc_cli.config import validate
    rows = []
    for group, option in options():
        model = type(getattr(validate(compose(group, option)), group))
        res = classify(model, section(group, option))
        if group == "experiment":
            for k, v in experiment_overrides(option).items():
                res[k] += [f"(override) {x}" for x in v]
        rows.append((f"{group}/{option}.yaml", res))
    return rows


def main(argv: list[str]) -> int:
    rows = report()
    total = {"redundant": 0, "intentional": 0, "required": 0, "unknown": 0}
    print(f"{'file':<42} {'redundant':>9} {'intentional':>11} {'required':>8}")
    for f, res in rows:
        for k in total:
            total[k] += len(res[k])
        print(f"{f:<42} {len(res['redundant']):>9} {len(res['intentional']):>11} {len(res['required']):>8}"
              + (f"   unknown: {res['unknown']}" if res["unknown"] else ""))
    print(f"{'total':<42} {total['redundant']:>9} {total['intentional']:>11} {total['required']:>8}")
    if "--counts" not in argv:
        print()
        for f, res in rows:
            print(f"{f}\n  redundant:   {', '.join(res['redundant']) or '-'}\n"
                  f"  intentional: {', '.join(res['intentional']) or '-'}"
                  + (f"\n  required:    {', '.join(res['required'])}" if res["required"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
