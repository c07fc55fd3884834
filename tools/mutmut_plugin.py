"""pytest plugin of `make mutate` (setup.cfg [mutmut] pytest_add_cli_args; docs/mutation.md, "How it runs").

mutmut runs the tests against its copy mutants/rlc_cli, whose every mutated file is rewritten (each function a
trampoline over its mutants). The design key hashes the bytes of the design sources (runner/design.py
DESIGN_SOURCES), so against the rewritten files every stored design of tests/data/designs would miss and be
recomputed (minutes per mutant) and the store's freshness tests would fail the clean run. Here the hash is taken
of the unmutated sources (this checkout's rlc_cli/, which mutants/ copies): a stored design is then the design of
the unmutated code, so a mutant of the design code is killed only by tests that compute what they check; the score
is a lower bound there (docs/mutation.md).
"""

from __future__ import annotations

from pathlib import Path

ORIGINAL = Path(__file__).resolve().parents[2] / "rlc_cli"  # mutants/tools/ -> the checkout's rlc_cli/


def pytest_configure(config) -> None:
    from rlc_cli.runner import design
    if Path(design.__file__).resolve().parents[1] == ORIGINAL.resolve():
        return  # not under mutmut: the sources are the real ones
    design._read_source = lambda rel: (ORIGINAL / rel).read_bytes()
    design._CODE_HASH.clear()
