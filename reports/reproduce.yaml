# `python -m reports.reproduce --scale <name>`: every run Tables 2-6 need (derived from
# reports/tables.yaml on the scale's datasets), then every table and figure.
tables: [table1, table2, table3, table4, table5, table6]
experiment: "reproduce-{scale}"   # MLflow experiment of the scale's runs (kept apart from ad-hoc runs)
# Every table scale trains on the whole training split (dataset.val=null), as the paper's tables do:
# nothing is selected there, so no validation split is held out. A scale may name its own `tables`
# (the rows it trains), `jobs` (runs at once, each on cores // jobs threads; --jobs overrides),
# `over` (what the tables' ± is over: eval | train | both; --over overrides), `claims: true` (also
# python -m reports.claims on its runs: claims.md) and `report: curves` (python -m reports.curves
# instead of the tables).
scales:
  curves:
    description: "learning curves (docs/convergence.md): the rows of Table 2 trained 100 epochs at constant lr with the validation split held out, the validation protocol every 10 epochs"
    datasets: [synthetic]
    tables: [table2]
    seeds: [0]
    jobs: 2
    report: curves
    overrides: [trainer.epochs=100, trainer.epochs_fix=100, trainer.val_every=10, eval.curve.every=10,
                eval.test=false, trainer.progress=false]
  smoke:
    description: "CI check of the whole pipeline: the default preset, 2 tiny epochs, the quick protocol, 2 runs at once, the claims"
    datasets: [synthetic]
    seeds: [0]
    jobs: 2
    claims: true
    overrides: [dataset.val=null, trainer=debug, eval=quick]
  default:
    description: "the default preset with the default trainer (30 epochs) and protocol (README tables)"
    datasets: [synthetic]
    seeds: [0]
    overrides: [dataset.val=null]
  variance:
    description: "the variance split (docs/evaluation.md): the rows of Table 2 at the default trainer and protocol (the default scale's runs for seed 0), 3 training seeds, 2 at once, ± over training seeds; every scale writes variance_split.md"
    datasets: [synthetic]
    tables: [table2]
    seeds: [0, 1, 2]
    jobs: 2
    over: train
    overrides: [dataset.val=null]
  converged:
    description: "every row of Tables 2-6 trained to its validation plateau (trainer=converged), 3 training seeds, 2 runs at once (docs/convergence.md: 149 min for the 39 jobs on 2 cores)"
    datasets: [synthetic]
    seeds: [0, 1, 2]
    jobs: 2
    over: both
    claims: true
    overrides: [dataset.val=null, trainer=converged, eval.diagnostics=false, trainer.progress=false]
  paper:
    description: "the GRAB-, NTU- and BABEL-like presets, 3 training seeds (many hours on 2 cores)"
    datasets: [synthetic_grab, synthetic_ntu, synthetic_babel]
    seeds: [0, 1, 2]
    overrides: [dataset.val=null]
