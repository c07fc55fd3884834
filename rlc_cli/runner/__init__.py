"""The imperative shell of one run, split by phase (each module imports only those before it):

* `rundir`  - the run directory: every file name, meta.json, atomic JSON;
* `design`  - the offline tube design and its cache;
* `build`   - scenario, plant, control problem, controller, preflight (capabilities resolved once);
* `recorders` - the sinks as a list of recorders;
* `loop`    - measure, decide, simulate, record;
* `task`    - the Hydra task of `rlc run`.
"""

from .build import build_controller, build_plant, build_scenario, control_problem, preflight, set_shape
from .design import DESIGN_VERSION, auto_lambda, block_spec, tube_design, weights, write_pending
from .loop import MAX_TRIALS, run_experiment
from .rundir import RunDir, write_json, write_meta
from .task import dir_suffix, hydra_entry

__all__ = ["DESIGN_VERSION", "MAX_TRIALS", "RunDir", "auto_lambda", "block_spec", "build_controller", "build_plant",
           "build_scenario", "control_problem", "dir_suffix", "hydra_entry", "preflight", "run_experiment",
           "set_shape", "tube_design", "weights", "write_json", "write_meta", "write_pending"]
