# mpq run: the primary config. Groups: env, approx, protocol (follows env), agent (per env
# defaults), logger, experiment (files in experiments/). The env, approx, protocol and agent
# options come from the components' registrations (no files here): each is its structured
# config schema (mpq_cli/config.py), which documents and validates each field.
defaults:
  - /schema/config@_here_
  - env: pendulum
  - approx: moving
  - protocol: ${env}
  - agent: ${env}
  - logger: default
  # per-problem settings of one approximator (conf/tuning/<env>_<approx>.yaml, where present)
  - optional tuning: ${env}_${approx}
  - experiment: null
  - override hydra/job_logging: mpq
  - override hydra/launcher: joblib
  - _self_

seed: 0

hydra:
  job:
    name: mpq
    chdir: false
  run:
    dir: results/runs/${now:%Y-%m-%d_%H-%M-%S-%f}_${hydra:runtime.choices.env}_${hydra:runtime.choices.approx}_s${seed}
  sweep:
    dir: results/sweeps/${now:%Y-%m-%d_%H-%M-%S-%f}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  callbacks:
    # a sweep's jobs.jsonl and its interrupt handling (mpq_cli/sweep.py)
    sweep_log:
      _target_: mpq_cli.sweep.SweepLog
  help:
    app_name: mpq run
    header: |
      mpq run: on-line Q-learning experiments (Moving Prototypes and its baselines).
      Examples:
        mpq run env=pendulum approx=moving
        mpq run -m env=seller approx=moving,table,batch seed=0,1,2,3,4
        mpq run -m experiment=table4_1
    footer: |
      Every run writes config.yaml, run.mcap, summary.json and run.log to its own
      directory under results/ (sweeps: results/sweeps/<time>/<job>). See the README.
    # Hydra's template, plus every setting of the chosen options with its documentation
    # (the mpq_settings_help resolver, mpq_cli.config.settings_help)
    template: |
      ${hydra.help.header}
      == Configuration groups ==
      Compose your configuration from those groups (group=option)

      $APP_CONFIG_GROUPS

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      == Settings of the chosen options ==
      ${mpq_settings_help:${env.name},${approx.name}}

      ${hydra.help.footer}
