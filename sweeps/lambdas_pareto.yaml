# λ_rec and λ_smooth of WAT's loss as a two-objective (Pareto) study on the validation split:
# maximise Acc, minimise FID to the validation motions (val_fid_te).
# Optuna cannot prune multi-objective studies, so no intermediate value is reported (pruner: none).
# The overlay `+sweep=lambdas_pareto` is the compromise Pareto trial (docs/sweeps.md), every Pareto trial
# is also written as `+sweep=lambdas_pareto_<k>`.
description: "WAT loss weights λ_rec, λ_smooth (log scales); Pareto front of validation Acc (max) and FID (min)"
overrides: [dataset=synthetic, method=wat, backbone=rnn, eval.validation=true]
space:
  lambda_rec:
    path: dataset.weights.${backbone.name}.rec
    type: float
    low: 1.0
    high: 1000.0
    log: true
  lambda_smooth:
    path: dataset.weights.${backbone.name}.smooth
    type: float
    low: 1.0
    high: 1000.0
    log: true
objectives:
  - {metric: val_acc, direction: maximize}
  - {metric: val_fid_te, direction: minimize}
intermediate: null
enqueue: [baseline]
n_trials: 16
workers: 1
storage: null
# a database storage: every running trial records Optuna's heartbeat every `interval` s; one silent for
# `grace` s (its worker died, on any machine) is failed and retried in its slot, at most `max_retry` times
heartbeat: {interval: 10, grace: 60, max_retry: 3}
sampler:
  seed: 0
  qmc_trials: 8
  qmc: {qmc_type: sobol, scramble: true}
  tpe: {n_startup_trials: 0}   # multi-objective TPE (Optuna 5's default sampler for several objectives)
pruner: {type: none}
