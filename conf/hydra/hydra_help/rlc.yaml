# @package hydra.hydra_help
# `rlc run --hydra-help` (rlc adds hydra/hydra_help=rlc): Hydra's own template lists --shell-completion, which
# does not work under the `run` subcommand (README, "Shell completion"); the same flags without it, and the
# completion that works.
template: |
  Hydra (${hydra.runtime.version}) flags of `rlc run` (https://hydra.cc)

  == Flags ==
  --help,-h : rlc run's help (config groups, options, examples)
  --hydra-help : this help
  --version : Show Hydra's version and exit
  --cfg,-c : Show config instead of running [job|hydra|all]
  --resolve : Used in conjunction with --cfg, resolve config interpolations before printing.
  --package,-p : Config package to show
  --run,-r : Run a job
  --multirun,-m : Run multiple jobs with the configured launcher and sweeper
  --config-path,-cp : A config directory to compose from instead of rlc's conf/ (validated the same way)
  --config-dir,-cd : Adds an additional config dir to the config search path
  --info,-i : Print Hydra information [all|config|defaults|defaults-tree|plugins|searchpath]
  Overrides : Any key=value arguments to override config values (use dots for.nested=overrides)

  Shell completion: `rlc --install-completion` (Typer; completes subcommands and overrides). Hydra's
  --shell-completion/-sc is not offered: under the `run` subcommand its script queries the wrong command line.

  == Configuration groups ==
  Compose your configuration from those groups (for example, append hydra/job_logging=disabled)

  $HYDRA_CONFIG_GROUPS

  Use '--cfg hydra' to show the Hydra config.
