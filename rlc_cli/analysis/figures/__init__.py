"""Paper-style figures from the run files (`rlc plot`): matplotlib on the Agg backend, PDF, SVG or PNG by suffix.

Kinds (each a function of the loaded runs, `data.load`, returning a Figure; tests read the artists back):
  trajectory   states and inputs over time in a grid, the constraints and the reference as lines (timeseries.py)
  parameters   the parameter set Theta_k over time; two parameters also as boxes in their plane (timeseries.py)
  tube         the planned nominal trajectory, its tube cross-sections, the constraints and the flown path (tube.py)
  cost         cost per iteration, or per run (the seeds' mean and range) for one-iteration runs (summary.py)
  solve_time   the per-step solve time per method on a log axis (summary.py)
One style (style.py): a fixed colour per method, its variants as line styles, seeds as the mean and a min-max band
with n in the legend, units in brackets on every axis, legends outside the axes.
"""

from __future__ import annotations

from pathlib import Path

from . import style  # noqa: F401 - selects the Agg backend before pyplot is used
from .data import RunData, duplicate_seeds, load, run_time, select  # noqa: F401
from .summary import cost, solve_time
from .timeseries import parameters, trajectory
from .tube import tube

KINDS = {"trajectory": trajectory, "parameters": parameters, "tube": tube, "cost": cost, "solve_time": solve_time}
FORMATS = (".pdf", ".svg", ".png")


def render(kind: str, data: list[RunData], states: list[str] | None = None, iteration: int | None = None):
    return KINDS[kind](data, states=states, iteration=iteration)


def save(fig, out: Path) -> Path:
    """Write the figure; the format is the file's suffix (PDF, SVG or PNG)."""
    import matplotlib.pyplot as plt
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with style.styled():
        fig.savefig(out, bbox_inches="tight", format=out.suffix.lstrip(".").lower() or "png")
    plt.close(fig)
    return out
