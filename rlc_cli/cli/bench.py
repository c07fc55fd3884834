"""`rlc bench`: per-step timing of the LC RAMPC step against a nominal MPC."""

from __future__ import annotations

from typing import Annotated

import typer


def bench(steps: Annotated[int, typer.Option(min=1, help="measured steps (>= 500 for the report)")] = 600,
          horizon: Annotated[int, typer.Option(min=1, max=500, help="MPC horizon N (1..500)")] = 20,
          seed: Annotated[int, typer.Option(min=0, help="seed of the random initial state of each episode (both "
                                            "controllers see the same states)")] = 0,
          plant: Annotated[str, typer.Option(help="altitude (2 states) | direct (the 12-state quadrotor, wind)")]
          = "altitude") -> None:
    """Per-step timing of the LC RAMPC step vs a PIQP nominal MPC measured in the same run (writes runs/bench/)."""
    from ..tasks.bench import run_bench, run_direct_bench
    if plant not in ("altitude", "direct"):
        typer.echo(f"rlc: invalid option:\n  --plant: expected altitude or direct, got {plant!r}", err=True)
        raise typer.Exit(2)
    (run_bench if plant == "altitude" else run_direct_bench)(steps=steps, horizon=horizon, seed=seed)
