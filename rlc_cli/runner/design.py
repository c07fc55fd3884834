"""The offline design of the tube methods (K, P, X0; core.design), cached on disk by a hash of everything it
depends on, and the weights a controller optimises."""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..core.contracts import ControlProblem, plant_spec
from ..core.design import TubeDesign, block_design, design_hash, design_tube
from ..core.models import AffineModel, Constraints
from ..core.polytope import Polytope
from ..config import RunConfig
from .rundir import json_default, write_json

# The design's code: the source files whose text the design's numbers depend on (design_tube and block_design, the
# polytope operations they call, the model's A(theta), B(theta) and hover input, and this module's choice of lambda
# and of the block design). Their bytes are hashed into every design's key, so any edit of them is a miss in every
# cache and store (tests/test_design_cache.py checks that every rlc_cli module these files import is listed here or
# in DESIGN_SOURCES_EXEMPT with the reason it cannot change a number).
DESIGN_SOURCES = ("core/design.py", "core/polytope.py", "core/models.py", "runner/design.py")
DESIGN_SOURCES_EXEMPT = {"core/contracts.py": "ControlProblem, a container (theta_vertices is redone here)",
                         "config.py": "RunConfig, whose values are inputs",
                         "runner/rundir.py": "writes the JSON files"}
# the layout of a cached entry (not the design code's version: the code is keyed by DESIGN_SOURCES' hash)
DESIGN_VERSION = "rlc-tube-design/5"
_PKG = Path(__file__).resolve().parents[1]
# key -> design JSON of every design this process computed or read: `rlc run` validates (preflight designs) and then
# runs the job in the same process, and a test session builds the same designs many times; a design is a pure
# function of its key, so it is computed once per process (each caller gets its own TubeDesign from the JSON)
_MEMO: dict[str, dict] = {}
_CODE_HASH: list[str] = []  # design_code_hash() of this process, computed once


def _read_source(rel: str) -> bytes:
    return (_PKG / rel).read_bytes()


def design_code_hash() -> str:
    """sha256 (16 hex digits) of DESIGN_SOURCES' bytes: part of every design key."""
    if not _CODE_HASH:
        h = hashlib.sha256()
        for rel in DESIGN_SOURCES:
            src = _read_source(rel)
            h.update(f"{rel}\0{len(src)}\0".encode() + src)
        _CODE_HASH.append(h.hexdigest()[:16])
    return _CODE_HASH[0]


def weights(rc: RunConfig, problem: ControlProblem):
    c = rc.controller
    to = lambda v: np.diag(v) if np.ndim(v) == 1 else np.asarray(v, float)  # noqa: E731
    Q = to(c.Q) if getattr(c, "Q", None) is not None else problem.Q  # allow: a pydantic field of the MPC configs
    R = to(c.R) if getattr(c, "R", None) is not None else problem.R  # allow: a pydantic field of the MPC configs
    return Q, R


def _enc(o):
    """JSON-able, exactly: arrays as nested lists, numpy scalars as Python ones, inf/nan as strings (JSON has none;
    write_json would make them null, which reads back as nan)."""
    if isinstance(o, dict):
        return {str(k): _enc(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, np.ndarray)):
        return [_enc(v) for v in (o.tolist() if isinstance(o, np.ndarray) else o)]
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return repr(o)  # 'inf', '-inf', 'nan'
    return o


def _arr(v) -> np.ndarray:
    return np.asarray(v, float)


def design_inputs(rc: RunConfig, problem: ControlProblem, plant=None) -> dict:
    """Everything numeric an offline design depends on (with the code's hash, the cache key); `compute_design`
    builds the design from this alone."""
    c, (Q, R) = rc.controller, weights(rc, problem)
    mod, cons = problem.model, problem.constraints
    inputs = {"A0": mod.A0, "A": mod.A, "B0": mod.B0, "B": mod.B, "E0": mod.E0, "E": mod.E, "dt": mod.dt,
              "F": cons.F, "G": cons.G, "f": cons.f, "W_H": problem.W.H, "W_h": problem.W.h, "x_ref": problem.x_ref,
              "theta_lo": problem.theta_lo, "theta_hi": problem.theta_hi, "x_bounds": problem.x_bounds,
              "u_bounds": problem.u_bounds, "Q": Q, "R": R, "lam": c.lam, "sdp_rate": c.sdp_rate,
              "max_facets": c.max_facets, "block": None}
    blocks = block_spec(rc, plant)
    if blocks is not None:
        inputs["block"] = {"pole": c.block_pole, "spec": blocks}
    return _enc(inputs)


def design_key(inputs: dict) -> str:
    return design_hash({"v": DESIGN_VERSION, "code": design_code_hash(), "inputs": inputs})


def compute_design(inputs: dict, hint: str | None = None) -> TubeDesign:
    """The offline design of `inputs` (design_inputs): the SDP/block gain, X0 and the constants; with lam 'auto'
    the best of AUTO_LAMBDAS (BLOCK_LAMBDAS for a block design); `hint` ends a block design's coupling error."""
    from ..core.design import DesignError
    from ..core.polytope import box_vertices
    a = {k: _arr(inputs[k]) for k in ("A0", "A", "B0", "B", "E0", "E", "F", "G", "f", "W_H", "W_h", "x_ref",
                                       "theta_lo", "theta_hi", "Q", "R")}
    model = AffineModel(A0=a["A0"], B0=a["B0"], E0=a["E0"], A=a["A"], B=a["B"], E=a["E"], dt=float(inputs["dt"]))
    cons = Constraints(F=a["F"], G=a["G"], f=a["f"])
    W, verts = Polytope(a["W_H"], a["W_h"]), box_vertices(a["theta_lo"], a["theta_hi"])
    x_bounds, u_bounds = tuple(_arr(b) for b in inputs["x_bounds"]), tuple(_arr(b) for b in inputs["u_bounds"])
    widths = a["theta_hi"] - a["theta_lo"]
    th_d = 0.5 * (a["theta_lo"] + a["theta_hi"])
    block, lam_cfg, max_facets = inputs["block"], inputs["lam"], int(inputs["max_facets"])

    def one(lam, rate):
        K = P = H_x = None
        if block is not None:
            blocks, T, shares = block["spec"]
            K, P, H_x = block_design(model, cons, verts, a["x_ref"], th_d, [list(b) for b in blocks], _arr(T),
                                     a["Q"], a["R"], lam, block["pole"], tuple(shares), x_bounds, u_bounds,
                                     max_facets=max_facets)
        try:
            return design_tube(model, cons, verts, W, a["Q"], a["R"], a["x_ref"], th_d, lam, float(np.max(widths)),
                               max_facets=max_facets, sdp_rate=rate, K=K, P=P, H_x=H_x, eta_widths=widths)
        except DesignError as e:
            if block is None or "contracts only" not in str(e):
                raise
            why = hint or "theta couples the plant's blocks, which a product X0 does not absorb"
            raise DesignError(f"{e}; block design: {why}") from None
    if lam_cfg == "auto" and block is not None:
        return auto_lambda(one, False, BLOCK_LAMBDAS)
    if lam_cfg == "auto":
        return auto_lambda(one, inputs["sdp_rate"] is not None)
    return one(lam_cfg, inputs["sdp_rate"])


def tube_design(rc: RunConfig, problem: ControlProblem, cache_dir: Path | None,
                pending: dict | None = None, plant=None) -> tuple[TubeDesign, str, bool]:
    """Offline design for a tube controller, cached by a hash of its inputs (plant + uncertainty + method config)
    and of the design code (DESIGN_SOURCES). An entry read from the store or the cache is used only when it is
    verified (`read_entry`); a bad one is said on stderr and recomputed. With `pending` (a dict), a new design is
    not written but stored there (path -> entry) for the caller to write."""
    c = rc.controller
    inputs = design_inputs(rc, problem, plant)
    key = design_key(inputs)
    path = cache_dir / f"design-{key}.json" if cache_dir is not None else None
    store = _store_dir()
    store_bad = False
    if key not in _MEMO and store is not None and (store / f"{key}.json").exists():
        data, why = read_entry(store / f"{key}.json", key)
        if data is not None:
            _MEMO[key] = data
        else:
            store_bad = True
            _say_bad(store / f"{key}.json", why)
    if key in _MEMO:  # `cached` keeps its meaning: the design was in the disk cache (or this process's memory only)
        on_disk = path is None or path.is_file() or (pending is not None and str(path) in pending)
        _keep(key, inputs, _MEMO[key], path, pending)
        return TubeDesign.from_json(_MEMO[key]), key, on_disk
    if pending is not None and path is not None and str(path) in pending:
        return TubeDesign.from_json(pending[str(path)]["design"]), key, True
    if path is not None and (path.exists() or path.is_symlink()):
        data, why = read_entry(path, key)
        if data is not None:
            _MEMO[key] = data
            return TubeDesign.from_json(data), key, True
        _say_bad(path, why)
    started = time.monotonic()  # a long phase of its own (seconds to a minute): say so, then how long it took
    print(f"rlc: computing the offline tube design for {c.name} (lambda {c.lam}; not cached, it is kept "
          f"for the next run{f' in {cache_dir}' if cache_dir is not None else ''})", file=sys.stderr, flush=True)
    hint = plant.block_coupling_hint if "block_coupling_hint" in plant_spec(type(plant)).offers else None
    d = compute_design(inputs, hint)
    print(f"rlc: offline design done in {time.monotonic() - started:.1f} s", file=sys.stderr, flush=True)
    _MEMO[key] = json.loads(json.dumps(d.to_json(), default=json_default))
    _keep(key, inputs, _MEMO[key], path, pending, fresh=True)
    _to_store(key, inputs, _MEMO[key], replace=store_bad)
    return d, key, False


# ---------------------------------------------------------------------------------------------- entries on disk
def _canon(o):
    """The form a JSON file holds (non-finite floats as null), for the checksum."""
    if isinstance(o, dict):
        return {k: _canon(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_canon(v) for v in o]
    return None if isinstance(o, float) and not math.isfinite(o) else o


def _checksum(entry: dict) -> str:
    body = {k: v for k, v in entry.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(_canon(body), sort_keys=True, separators=(",", ":"), allow_nan=False)
                          .encode()).hexdigest()


def make_entry(key: str, inputs: dict, design: dict) -> dict:
    """A cache/store file: the design with its inputs (so it can be recomputed and checked), the code's hash and a
    sha256 of all of it."""
    entry = {"format": DESIGN_VERSION, "key": key, "code": design_code_hash(), "inputs": inputs,
             "design": json.loads(json.dumps(_canon(json.loads(json.dumps(design, default=json_default)))))}
    entry["sha256"] = _checksum(entry)
    return entry


def verify_entry(entry, key: str) -> str | None:
    """Why a parsed entry must not be used for `key` (None: it may): the layout, the checksum, the key (recomputed
    from the entry's inputs and this process's code hash) and the invariants of the design (`design_faults`)."""
    from ..core.design import design_faults
    if not isinstance(entry, dict) or entry.get("format") != DESIGN_VERSION:
        return f"not a {DESIGN_VERSION} entry"
    if entry.get("sha256") != _checksum(entry):
        return "its checksum does not match its content"
    if entry.get("key") != key or entry.get("code") != design_code_hash():
        return "it was made for another key or by another version of the design code"
    try:
        if design_key(entry["inputs"]) != key:
            return "its inputs do not hash to its key"
        inp, d = entry["inputs"], TubeDesign.from_json(entry["design"])
        faults = design_faults(d, _arr(inp["F"]), _arr(inp["G"]), Polytope(_arr(inp["W_H"]), _arr(inp["W_h"])))
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, RuntimeError) as e:
        return f"malformed ({type(e).__name__}: {e})"
    return "; ".join(faults) if faults else None


def read_entry(path: Path, key: str) -> tuple[dict | None, str]:
    """(the design JSON of a verified entry, '') or (None, why it is not used). Only a regular file is read."""
    try:
        if path.is_symlink() or not path.is_file():
            return None, "not a regular file"
        if path.stat().st_size > 64 << 20:
            return None, "larger than 64 MiB"
        entry = json.loads(path.read_text())
    except OSError as e:
        return None, f"cannot be read ({e.strerror or e})"
    except (ValueError, RecursionError) as e:
        return None, f"not JSON ({type(e).__name__})"
    why = verify_entry(entry, key)
    return (entry["design"], "") if why is None else (None, why)


def _say_bad(path: Path, why: str) -> None:
    print(f"rlc: warning: the offline design {path} is not used: {why}; it is recomputed", file=sys.stderr,
          flush=True)


def _write(path: Path, entry: dict, where: str) -> None:
    """Write an entry; a directory that cannot be written is said once on stderr (the design is still used)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, entry)
    except OSError as e:
        print(f"rlc: warning: cannot keep the offline design in {where} {path.parent} ({e.strerror or e}); it is "
              "recomputed by the next run", file=sys.stderr, flush=True)


def _store_dir() -> Path | None:
    """`RLC_DESIGN_STORE`: a directory of designs (<hash>.json) consulted before one is computed, shared by every
    process that sees the variable (a team's or a test session's designs; the key changes with the design's inputs
    and the design code, so a stale file is never read, and each is verified before use); with
    `RLC_DESIGN_STORE_RECORD=1` new designs are added to it."""
    import os
    d = os.environ.get("RLC_DESIGN_STORE")
    return Path(d) if d else None


def _to_store(key: str, inputs: dict, data: dict, replace: bool = False) -> None:
    import os
    d = _store_dir()
    if d is None or os.environ.get("RLC_DESIGN_STORE_RECORD") != "1" or ((d / f"{key}.json").exists() and not replace):
        return
    _write(d / f"{key}.json", make_entry(key, inputs, data), "the design store")


def _keep(key: str, inputs: dict, data: dict, path: Path | None, pending: dict | None, fresh: bool = False) -> None:
    """Put a design into the disk cache (or, while validating, into `pending`) unless it is there already."""
    if path is None or (not fresh and (path.is_file() or (pending is not None and str(path) in pending))):
        return
    if pending is not None:
        pending[str(path)] = make_entry(key, inputs, data)
    else:
        _write(path, make_entry(key, inputs, data), "the design cache")


def write_pending(pending: dict) -> None:
    """Write designs computed during validation (after every job validated: a failed command writes nothing). An
    OSError is raised (the command names the unwritable runner.cache_dir before anything runs)."""
    for path, entry in pending.items():
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_json(Path(path), entry)


AUTO_LAMBDAS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
BLOCK_LAMBDAS = (0.8, 0.9)  # the block design's candidates (below 0.8 the 4-state blocks need > 200 facets)


def block_spec(rc: RunConfig, plant):
    """(blocks, T, shares) for `core.design.block_design` when the controller's design is block (or auto and the
    plant's spec offers `design_blocks`), else None."""
    c = rc.controller
    mode = getattr(c, "design", "sdp")  # allow: a pydantic field of the tube configs (sdp for a plugin without it)
    if mode == "sdp" or "design_blocks" not in plant_spec(type(plant)).offers:
        if mode == "block":
            raise ValueError(f"controller.design: block needs a plant that declares its decoupled blocks "
                             f"({rc.plant.name} does not)")
        return None
    blocks, T, shares = plant.design_blocks()
    if c.block_shares is not None:
        if len(c.block_shares) != len(blocks):
            raise ValueError(f"controller.block_shares: {len(blocks)} values needed (one per block), got "
                             f"{len(c.block_shares)}")
        shares = tuple(c.block_shares)
    return blocks, T, shares


def auto_lambda(design_fn, with_rate: bool, candidates=AUTO_LAMBDAS) -> TubeDesign:
    """`controller.lam=auto`: the contraction rate (from AUTO_LAMBDAS, SDP rate 0.95 lambda) whose design has the
    smallest stationary tube relative to the terminal scaling, s_inf / a_f (feasibility near the reference needs
    s_inf < a_f). Designs that fail are skipped; if all fail, the last error is raised."""
    from ..core.design import DesignError
    best, err = None, None
    for lam in candidates:
        try:
            d = design_fn(lam, 0.95 * lam if with_rate else None)
        except (DesignError, RuntimeError) as e:  # RuntimeError: an LP of the design failed numerically
            err = e
            continue
        if not np.isfinite(d.s_stationary):
            continue
        if best is None or d.s_stationary / d.a_f < best.s_stationary / best.a_f:
            best = d
    if best is None:
        raise DesignError(f"lam=auto: no contraction rate in {candidates} gives a valid design (last: {err})")
    return best
