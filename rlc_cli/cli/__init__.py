"""`rlc`'s command line (the Typer app in app.py), one module per command group: run.py and validate.py
(`rlc run`), bookkeeping.py (show, ls, diff, tag, note), archive.py (archive, rm), resume.py, listing.py (list),
view.py, plot.py, compare.py (compare, report), reproduce.py, new.py, bench.py; common.py holds the option checks
and error messages they share."""

from .app import app, main
from .run import claim_output
from .validate import check_sweep_layout, expand_jobs, validate_overrides

__all__ = ["app", "check_sweep_layout", "claim_output", "expand_jobs", "main", "validate_overrides"]
