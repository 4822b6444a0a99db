# λ_rec and λ_smooth of WAT's loss (paper eq. 6) on log scales: maximise the action accuracy (Acc) of
# the predicted futures. `python -m sweeps study=lambdas [--n-trials N] [--workers W] [overrides...]`;
# the format of this file is described in docs/sweeps.md.
description: "WAT loss weights λ_rec, λ_smooth (log scales); maximise validation Acc; median pruning on the validation reconstruction loss"
# every trial; command-line overrides come after these. eval.validation: the objectives are measured on the
# validation split (carved from the training subjects); trials never select on the test split
overrides: [dataset=synthetic, method=wat, backbone=rnn, eval.validation=true]
space:
  lambda_rec:
    path: dataset.weights.${backbone.name}.rec      # ${...} is resolved against each trial's config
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
  - {metric: val_acc, direction: maximize}           # any key of wat.run.run's metrics (val_acc, val_fid_te, ...)
# reported every trainer.val_every epochs for the pruner; the unweighted reconstruction term (val_loss is
# weighted by the very λ searched here, so it does not compare across trials)
intermediate: {metric: val_rec, direction: minimize}
enqueue: [baseline]         # trial 0 = the config's own weights (the paper's), the reference point
n_trials: 16
workers: 1
storage: null               # null: the journal file <paths.output_dir>/sweeps/<study>/journal.log
# a database storage: every running trial records Optuna's heartbeat every `interval` s; one silent for
# `grace` s (its worker died, on any machine) is failed and retried in its slot, at most `max_retry` times
heartbeat: {interval: 10, grace: 60, max_retry: 3}
sampler:
  seed: 0
  qmc_trials: 8             # trials 0..7: points of one scrambled Sobol sequence; TPE from trial 8
  qmc: {qmc_type: sobol, scramble: true}
  tpe: {n_startup_trials: 0}   # TPESampler arguments; its start-up is the QMC phase (Optuna 5: multivariate, constant liar)
pruner: {type: median, n_startup_trials: 4, n_warmup_steps: 4, interval_steps: 1}
