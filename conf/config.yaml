# rlc default experiment: decoupled quadrotor altitude loop, set-membership learning, lambda-contractive RAMPC.
# Each option's YAML holds only what differs from its class's pydantic defaults: the `schema/...` entries merge those
# defaults (registered by rlc_cli/compose.py: register_defaults) under the chosen option, so every key can be
# overridden and `rlc run --cfg job` prints them all. A plugin option (`_target_`) has no schema node: its YAML is whole.
defaults:
  - optional schema/plant@plant: ${plant}
  - optional schema/uncertainty@uncertainty: ${uncertainty}
  - optional schema/controller@controller: ${controller}
  - optional schema/scenario@scenario: ${scenario}
  - schema/runner@runner: base
  - schema/logging@logging: base
  - plant: quadrotor_altitude
  - uncertainty: set_membership
  - controller: lambda_tube
  - scenario: mass_drop
  - runner: default
  - logging: default
  - _self_

seed: 0
out_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}${rlc_suffix:${hydra.job.override_dirname}}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}${rlc_suffix:${hydra.job.override_dirname}}
  job:
    name: rlc
    chdir: false
    config:
      override_dirname:
        exclude_keys: [hydra.launcher.n_jobs, logging.rerun, logging.parquet, logging.print_summary, runner.progress, runner.cache_dir, runner.overwrite]
  help:
    app_name: rlc run
    header: |
      rlc run: one experiment (or, with -m, a sweep) from Hydra overrides.
      Every value is validated before anything runs; a bad override exits with code 2.
    footer: |
      Examples:
        rlc run controller=robust_tube seed=3
        rlc run controller.horizon=30 runner.iterations=3 seed=4
        rlc run -m controller=nominal_mpc,lambda_tube,robust_tube seed=0,1 hydra/launcher=joblib
      `rlc list` describes every option; `rlc show RUN_DIR` summarises a run.
    template: |
      ${hydra.help.header}
      == Configuration groups ==
      Compose your configuration from those groups (group=option)

      ${rlc_config_groups:}
      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
