"""Which compiled kernels a process uses (docs/kernels.md), decided once at import of the module that asks: the
extensions built from the .pyx files by `make install` where a C compiler is, or the numpy reference they are
tested against, which stays the definition and the fallback.

`load(module)` imports one extension unless the environment variable RLC_NO_KERNELS is set (not empty, not "0");
it returns (the module or None, why not). `notice(text)` prints a one-line notice on stderr once per process and
text, for the first object that would have used a kernel that is off. `own_affine(model, *methods)`: the model is an
`AffineModel` whose named methods are AffineModel's own, so a kernel may compute them from its arrays."""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from types import ModuleType

FORCED_OFF = os.environ.get("RLC_NO_KERNELS", "").strip() not in ("", "0")
_noticed: set[str] = set()


def load(module: str) -> tuple[ModuleType | None, str]:
    """(the compiled module, "") or (None, the reason it is off)."""
    if FORCED_OFF:
        return None, "RLC_NO_KERNELS is set"
    if importlib.util.find_spec(module) is None:  # no C compiler at install, or not installed
        return None, "not built; make install builds them where a C compiler is"
    try:
        return importlib.import_module(module), ""
    except ImportError as e:  # built but unusable here (another Python, a broken build)
        return None, f"the built extension does not import: {e}"


def notice(text: str) -> None:
    if text not in _noticed:
        _noticed.add(text)
        print(text, file=sys.stderr)


def own_affine(model, *methods: str) -> bool:
    """`model` is an AffineModel and none of `methods` is overridden by its class."""
    from .models import AffineModel
    cls = type(model)
    return isinstance(model, AffineModel) and all(getattr(cls, m) is getattr(AffineModel, m) for m in methods)
