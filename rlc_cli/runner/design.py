"""The offline design of the tube methods (K, P, X0; core.design), cached on disk by a hash of everything it
depends on, and the weights a controller optimises."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.contracts import ControlProblem
from ..core.design import TubeDesign, block_design, design_hash, design_tube
from ..config import RunConfig
from .rundir import json_default, write_json

DESIGN_VERSION = "4"
# key -> design JSON of every design this process computed or read: `rlc run` validates (preflight designs) and then
# runs the job in the same process, and a test session builds the same designs many times; a design is a pure
# function of its key, so it is computed once per process (each caller gets its own TubeDesign from the JSON)
_MEMO: dict[str, dict] = {}


def weights(rc: RunConfig, problem: ControlProblem):
    c = rc.controller
    to = lambda v: np.diag(v) if np.ndim(v) == 1 else np.asarray(v, float)  # noqa: E731
    Q = to(c.Q) if getattr(c, "Q", None) is not None else problem.Q
    R = to(c.R) if getattr(c, "R", None) is not None else problem.R
    return Q, R


def _problem_payload(problem: ControlProblem) -> dict:
    """Everything numeric an offline design depends on (the cache key)."""
    mod, cons = problem.model, problem.constraints
    return {"A0": mod.A0, "A": mod.A, "B0": mod.B0, "B": mod.B, "E0": mod.E0, "E": mod.E, "dt": mod.dt,
            "F": cons.F, "G": cons.G, "f": cons.f, "W_H": problem.W.H, "W_h": problem.W.h, "x_ref": problem.x_ref,
            "theta_lo": problem.theta_lo, "theta_hi": problem.theta_hi}


def tube_design(rc: RunConfig, problem: ControlProblem, cache_dir: Path | None,
                pending: dict | None = None, plant=None) -> tuple[TubeDesign, str, bool]:
    """Offline design for a tube controller, cached by a hash of plant + uncertainty + method config. With
    `pending` (a dict), a new design is not written but stored there (path -> json) for the caller to write."""
    c = rc.controller
    Q, R = weights(rc, problem)
    blocks = block_spec(rc, plant)
    payload = {"v": DESIGN_VERSION, "problem": _problem_payload(problem), "Q": Q, "R": R, "lam": c.lam,
               "sdp_rate": c.sdp_rate, "max_facets": c.max_facets}
    if blocks is not None:
        payload["block"] = {"pole": c.block_pole, "spec": blocks}
    key = design_hash(payload)
    path = cache_dir / f"design-{key}.json" if cache_dir is not None else None
    if key not in _MEMO and (stored := _from_store(key)) is not None:
        _MEMO[key] = stored
    if key in _MEMO:  # `cached` keeps its meaning: the design was in the disk cache (or this process's memory only)
        on_disk = path is None or path.is_file() or (pending is not None and str(path) in pending)
        _keep(_MEMO[key], path, pending)
        return TubeDesign.from_json(_MEMO[key]), key, on_disk
    if pending is not None and path is not None and str(path) in pending:
        return TubeDesign.from_json(pending[str(path)]), key, True
    if path is not None and path.is_file():
        try:
            data = json.loads(path.read_text())
            d = TubeDesign.from_json(data)
            _MEMO[key] = data
            return d, key, True
        except (ValueError, TypeError, KeyError):
            pass
    from ..core.design import DesignError
    started = time.monotonic()  # a long phase of its own (seconds to a minute): say so, then how long it took
    print(f"rlc: computing the offline tube design for {c.name} (lambda {c.lam}; not cached, it is kept "
          f"for the next run{f' in {cache_dir}' if cache_dir is not None else ''})", file=sys.stderr, flush=True)
    widths = problem.theta_hi - problem.theta_lo
    th_d = 0.5 * (problem.theta_lo + problem.theta_hi)

    def one(lam, rate):
        K = P = H_x = None
        if blocks is not None:
            K, P, H_x = block_design(problem.model, problem.constraints, problem.theta_vertices, problem.x_ref, th_d,
                                     blocks[0], blocks[1], Q, R, lam, c.block_pole, blocks[2], problem.x_bounds,
                                     problem.u_bounds, max_facets=c.max_facets)
        try:
            return design_tube(problem.model, problem.constraints, problem.theta_vertices, problem.W, Q, R,
                               problem.x_ref, th_d, lam, float(np.max(widths)), max_facets=c.max_facets,
                               sdp_rate=rate, K=K, P=P, H_x=H_x, eta_widths=widths)
        except DesignError as e:
            if blocks is None or "contracts only" not in str(e):
                raise
            why = getattr(plant, "block_coupling_hint", None) or \
                "theta couples the plant's blocks, which a product X0 does not absorb"
            raise DesignError(f"{e}; block design: {why}") from None
    if c.lam == "auto" and blocks is not None:
        d = auto_lambda(one, False, BLOCK_LAMBDAS)
    elif c.lam == "auto":
        d = auto_lambda(one, c.sdp_rate is not None)
    else:
        d = one(c.lam, c.sdp_rate)
    print(f"rlc: offline design done in {time.monotonic() - started:.1f} s", file=sys.stderr, flush=True)
    _MEMO[key] = json.loads(json.dumps(d.to_json(), default=json_default))
    _keep(_MEMO[key], path, pending, fresh=True)
    _to_store(key, _MEMO[key])
    return d, key, False


def _store_dir() -> Path | None:
    """`RLC_DESIGN_STORE`: a directory of designs (<hash>.json) consulted before one is computed, shared by every
    process that sees the variable (a team's or a test session's designs; the key changes with anything the design
    depends on, so a stale file is never read); with `RLC_DESIGN_STORE_RECORD=1` new designs are added to it."""
    import os
    d = os.environ.get("RLC_DESIGN_STORE")
    return Path(d) if d else None


def _from_store(key: str) -> dict | None:
    d = _store_dir()
    if d is None or not (d / f"{key}.json").is_file():
        return None
    try:
        return json.loads((d / f"{key}.json").read_text())
    except (OSError, ValueError):
        return None


def _to_store(key: str, data: dict) -> None:
    import os
    d = _store_dir()
    if d is None or os.environ.get("RLC_DESIGN_STORE_RECORD") != "1" or (d / f"{key}.json").is_file():
        return
    d.mkdir(parents=True, exist_ok=True)
    write_json(d / f"{key}.json", data)


def _keep(data: dict, path: Path | None, pending: dict | None, fresh: bool = False) -> None:
    """Put a design into the disk cache (or, while validating, into `pending`) unless it is there already."""
    if path is None or (not fresh and (path.is_file() or (pending is not None and str(path) in pending))):
        return
    if pending is not None:
        pending[str(path)] = data
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, data)


def write_pending(pending: dict) -> None:
    """Write designs computed during validation (after every job validated: a failed command writes nothing)."""
    for path, data in pending.items():
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        write_json(p, data)


AUTO_LAMBDAS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
BLOCK_LAMBDAS = (0.8, 0.9)  # the block design's candidates (below 0.8 the 4-state blocks need > 200 facets)


def block_spec(rc: RunConfig, plant):
    """(blocks, T, shares) for `core.design.block_design` when the controller's design is block (or auto and the
    plant declares `design_blocks`), else None."""
    c = rc.controller
    mode = getattr(c, "design", "sdp")
    if mode == "sdp" or not hasattr(plant, "design_blocks"):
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
