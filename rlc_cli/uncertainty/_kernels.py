"""Which implementation runs the per-step set-membership update and LMS step (docs/kernels.md), declared once per
process: the compiled kernels (`_kernels_c`, built from _kernels_c.pyx by `make install` where a C compiler is) or
the numpy reference in set_membership.py and point_estimate.py, which stays the definition the kernels are tested
against and the fallback.

`ENABLED` is decided at import: the extension imports and the environment variable RLC_NO_KERNELS is unset, empty
or "0". Without the kernels the first estimator that would have used one prints a one-line notice on stderr (once
per process). The estimators ask here at construction (`set_membership_kernel`, `lms_kernel`) and keep what they
get, so a step never probes."""
from __future__ import annotations

import numpy as np

from ..core import kernels

FORCED_OFF = kernels.FORCED_OFF
compiled, WHY = kernels.load(f"{__package__}._kernels_c")
ENABLED = compiled is not None


def _fallback_notice() -> None:
    kernels.notice(f"rlc: compiled kernels off ({WHY}); the set-membership and LMS updates run the numpy reference "
                   "(docs/kernels.md)")


def affine_arrays(model) -> tuple | None:
    """The arrays the kernels compute D(x, u) and d(x+, x, u) from, for an `AffineModel` whose regressor and offset
    are AffineModel's own; None for any other model (its regressor is Python code: the rows are computed there)."""
    if not kernels.own_affine(model, "regressor", "offset", "step"):
        return None
    return tuple(np.ascontiguousarray(a, dtype=float) for a in (model.A, model.B, model.E, model.A0, model.B0,
                                                                 model.E0))


def set_membership_kernel(model, H_w, h, p: int, hypercube: bool, use: bool | None = None):
    """The compiled update of one estimator (`_kernels_c.SetMembershipKernel`), or None for the numpy reference.
    `use`: None follows `ENABLED`, False asks for the reference, True for the kernel (an error when not built)."""
    if not _wanted(use):
        return None
    return compiled.SetMembershipKernel(H_w, h, p, hypercube, affine_arrays(model))


def lms_kernel(model, use: bool | None = None):
    """The compiled LMS step for an AffineModel (`_kernels_c.LMSKernel`), or None (the reference, or another
    model: its `step` is Python code)."""
    arrays = affine_arrays(model)
    if arrays is None or not _wanted(use):
        return None
    return compiled.LMSKernel(arrays)


def _wanted(use: bool | None) -> bool:
    if use is False:
        return False
    if compiled is None:
        if use:
            raise RuntimeError(f"the compiled kernels were asked for but are off: {WHY}")
        _fallback_notice()
        return False
    return True
