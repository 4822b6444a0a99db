# Declarative specs of the paper's Tables 1-6 (one entry per table under `tables`), read by
# `python -m reports.build`. A table is the product of its row axes and its column axes; every axis
# entry contributes a run selector (`select`: tags dataset / method / backbone / ablation) and/or the
# metric of the cell (`metric`, a template formatted with the entries' `vars`). A cell aggregates the
# finished runs its merged selector picks (one (dataset, method, backbone, ablation) group) over seeds.
#
# Axis kinds: `dataset` (the datasets present in the runs, in `datasets` order, or --datasets),
# `metric`, and named entry lists (`methods`, `backbones`, ...). `best_within`: row axes whose values
# must match for two rows to compete for the bold best value of a column (null: no bold).
# `references`: entries of the `references` list added as italic rows below each block of the outermost
# row axis (their own selector, not the table's filter; never bold); `metric_as` makes a row show another
# metric in a column; the flags of reports.tables.reference_flags are printed under the table.
# A metric's `undefined_with: <sibling>`: a cell whose runs logged the sibling but this metric as NaN
# (undefined, not missing) shows n/a instead of a dash (reports.tables.UNDEFINED).

axis_names:  # header of a row axis (Markdown / CSV column name)
  dataset: Dataset
  methods: Method
  backbones: Backbone
  ablations5: Ablation
  ablations6: Ablation
  step_metrics: Metric
  metrics: Metric
  steps: Step
  data_stats: Statistic

datasets:  # display names and block order (LaTeX / Markdown)
  synthetic: {latex: "Synthetic", md: "Synthetic"}
  synthetic_grab: {latex: "GRAB-like", md: "GRAB-like"}
  synthetic_ntu: {latex: "NTU-like", md: "NTU-like"}
  synthetic_babel: {latex: "BABEL-like", md: "BABEL-like"}
  grab: {latex: "GRAB", md: "GRAB"}
  ntu: {latex: "NTU", md: "NTU"}
  babel: {latex: "BABEL", md: "BABEL"}
  humanact12: {latex: "HumanAct12", md: "HumanAct12"}

metrics:  # better: higher | lower | null (no bold); decimals as in the paper
  acc: {latex: 'Acc $\uparrow$', md: "Acc ↑", better: higher, decimals: 1}
  fid_tr: {latex: '$FID_{tr}\downarrow$', md: "FID_tr ↓", better: lower, decimals: 2}
  fid_te: {latex: '$FID_{te}\downarrow$', md: "FID_te ↓", better: lower, decimals: 2}
  div_w: {latex: '$Div_w\uparrow$', md: "Div_w ↑", better: higher, decimals: 2}
  div: {latex: '$Div\uparrow$', md: "Div ↑", better: higher, decimals: 2}
  ade_w: {latex: '$ADE_w\downarrow$', md: "ADE_w ↓", better: lower, decimals: 2}
  ade: {latex: '$ADE\downarrow$', md: "ADE ↓", better: lower, decimals: 2}
  # the diagnostics table (not in the paper; docs/evaluation.md)
  acc_gtlen: {latex: 'Acc@GT len.', md: "Acc@GT len.", better: null, decimals: 1}
  acc_own: {latex: 'Acc GT label', md: "Acc GT label", better: null, decimals: 1}
  acc_other: {latex: 'Acc other labels', md: "Acc other labels", better: null, decimals: 1}
  diag_acc_posterior: {latex: 'Acc posterior', md: "Acc posterior", better: null, decimals: 1}
  pred_len: {latex: 'pred. len.', md: "pred. len.", better: null, decimals: 1}
  # length against the GT oracle (eq. 8 on the history's GT future then static frames; docs/evaluation.md);
  # len_corr is NaN where a side is constant (a method that never stops): the cell shows n/a
  oracle_len: {latex: 'oracle len.', md: "oracle len.", better: null, decimals: 1}
  len_err: {latex: 'len. err.', md: "len. err.", better: null, decimals: 1}
  len_corr: {latex: 'len. corr.', md: "len. corr.", better: null, decimals: 2, undefined_with: len_err}

methods:  # baselines ignore the backbone; their runs carry the default (rnn)
  act2mot: {latex: "Act2Mot [17]", md: "Act2Mot", select: {method: act2mot, backbone: rnn}}
  dlow: {latex: "DLow [56]", md: "DLow", select: {method: dlow, backbone: rnn}}
  actor: {latex: "ACTOR [42]", md: "ACTOR", select: {method: actor, backbone: rnn}}
  wat_rnn: {latex: "Ours (RNN)", md: "Ours (RNN)", select: {method: wat, backbone: rnn}}
  wat_tran: {latex: "Ours (Tran.)", md: "Ours (Tran.)", select: {method: wat, backbone: transformer}}

# Reference rows (baselines/reference.py; docs/baselines.md, "Reference predictors"): not methods, never
# bold. `role` tells reports.tables.reference_flags which row is which. The GT oracle's Acc is its own-label
# Acc (it ignores the label; its other-label Acc is not a ceiling of anything).
references:
  oracle: {latex: "GT oracle", md: "GT oracle", role: oracle, metric_as: {acc: acc_own},
           select: {method: oracle, backbone: rnn, ablation: both}}
  label_blind: {latex: "Label-blind", md: "Label-blind", role: label_blind,
                select: {method: label_blind, backbone: rnn, ablation: both}}
  neighbour: {latex: "Nearest neighbour", md: "Nearest neighbour", role: neighbour,
              select: {method: neighbour, backbone: rnn, ablation: both}}
reference_note: >-
  Italic rows are reference predictors, not methods (never bold): the GT oracle (the history's own GT
  future; its Acc is the own-label Acc, the ceiling of a method's), the label-blind continuation (the same
  future for every label) and the nearest training neighbour (a training clip joined as a pseudo transition).

backbones:
  rnn: {latex: "RNN", md: "RNN", select: {backbone: rnn}}
  transformer: {latex: "Tran.", md: "Tran.", select: {backbone: transformer}}

steps:
  s1: {latex: "1$_{st}$", md: "1st", vars: {step: 1}}
  s2: {latex: "2$_{nd}$", md: "2nd", vars: {step: 2}}
  s3: {latex: "3$_{rd}$", md: "3rd", vars: {step: 3}}
  s4: {latex: "4$_{th}$", md: "4th", vars: {step: 4}}
  s5: {latex: "5$_{th}$", md: "5th", vars: {step: 5}}

step_metrics:  # Table 4 rows: the per-step metrics of the 5-action recursion
  acc: {latex: 'Acc $\uparrow$', md: "Acc ↑", metric: "step{step}_acc", better: higher, decimals: 1}
  fid_tr: {latex: '$FID_{tr}\downarrow$', md: "FID_tr ↓", metric: "step{step}_fid_tr", better: lower, decimals: 2}
  fid_te: {latex: '$FID_{te}\downarrow$', md: "FID_te ↓", metric: "step{step}_fid_te", better: lower, decimals: 2}
  div_w: {latex: '$Div_w\uparrow$', md: "Div_w ↑", metric: "step{step}_div_w", better: higher, decimals: 2}
  div: {latex: '$Div\uparrow$', md: "Div ↑", metric: "step{step}_div", better: higher, decimals: 2}

ablations5:  # Table 5 rows
  no_padding: {latex: "w/o padding", md: "w/o padding", select: {ablation: no_padding}}
  no_weakly_sup: {latex: "w/o weakly-sup", md: "w/o weakly-sup", select: {ablation: no_weakly_sup}}
  both: {latex: "w/ both", md: "w/ both", select: {ablation: both}}

ablations6:  # Table 6 rows: gt-transi vs weakly-sup (padding always on)
  none: {latex: "w/o both", md: "w/o both", select: {ablation: no_weakly_sup}}
  gt_transi: {latex: "w/ gt-transi", md: "w/ gt-transi", select: {ablation: gt_transi}}
  weakly_sup: {latex: "w/ weakly-sup", md: "w/ weakly-sup", select: {ablation: both}}
  both: {latex: "w/ both", md: "w/ both", select: {ablation: gt_transi_weakly_sup}}

data_stats:  # Table 1 columns: values of the data_* metrics every run logs (not aggregated)
  motion_len: {latex: "motion len.", md: "motion len.", value: "{data_len_min:.0f}-{data_len_max:.0f}"}
  train: {latex: "train", md: "train", value: "{data_train:.0f}"}
  test: {latex: "test", md: "test", value: "{data_test:.0f}"}
  transi: {latex: "transi.", md: "transi.", value: "{data_transitions:.0f}"}
  action: {latex: "action", md: "action", value: "{data_actions:.0f}"}

tables:
  table1:
    title: "Datasets' details"
    caption: >-
      \textbf{Datasets' details.} The range of motion length in frames, the number of training/testing
      samples, the number of training samples with action transitions and the number of actions.
    label: tab:datasets
    kind: values
    rows: [dataset]
    columns: [data_stats]
  table2:
    title: "Quantitative results"
    caption: >-
      \textbf{Quantitative results.} Action recognition accuracy (Acc), FID to the training data
      ($FID_{tr}$) and to the testing split ($FID_{te}$), diversity after ($Div_w$) and before ($Div$) DTW.
    label: tab:quantitative
    filter: {ablation: both}
    rows: [dataset, methods]
    columns: [metrics]
    metrics: [acc, fid_tr, fid_te, div_w, div]
    references: [oracle, label_blind, neighbour]
    best_within: [dataset]
  table3:
    title: "Results of prediction accuracy"
    caption: >-
      \textbf{Results of prediction accuracy} (best of the samples drawn with the GT label).
    label: tab:ade
    filter: {ablation: both}
    rows: [methods]
    columns: [dataset, metrics]
    metrics: [ade_w, ade]
    best_within: []
  table4:
    title: "Results on prediction with action label sequences"
    caption: >-
      \textbf{Results on prediction with action label sequences} (Ours (RNN), 5-action recursion).
    label: tab:sequences
    filter: {method: wat, backbone: rnn, ablation: both}
    rows: [dataset, step_metrics]
    columns: [steps]
    best_within: null
  table5:
    title: "Ablation studies (padding, weakly-sup)"
    caption: >-
      \textbf{Ablation studies} on generating additional static frames (padding) and
      weakly-supervised action transition learning (weakly-sup).
    label: tab:ablation
    filter: {method: wat}
    rows: [dataset, backbones, ablations5]
    columns: [metrics]
    metrics: [acc, fid_tr, fid_te, div_w, div]
    references: [oracle, label_blind, neighbour]
    best_within: [dataset, backbones]
  table6:
    title: "Ablation studies (gt-transi vs weakly-sup)"
    caption: >-
      \textbf{Ablation studies} on training with ground-truth transitions vs our weakly-supervised
      action transition learning (datasets with real transitions only).
    label: tab:gt_transi
    filter: {method: wat}
    only_datasets_with_transitions: true
    rows: [dataset, backbones, ablations6]
    columns: [metrics]
    metrics: [acc, fid_tr, fid_te, div_w, div]
    references: [oracle, label_blind, neighbour]
    best_within: [dataset, backbones]
  diagnostics:
    title: "Diagnostics: does it stop, does it follow the label, does its prior cover its posterior"
    caption: >-
      \textbf{Diagnostics} (not in the paper). Acc at the variance stop and with every sample read at its
      history's GT length (Acc@GT len.); Acc of the samples drawn with the history's own label and with
      the other labels; Acc with the codes drawn from the posterior of the encoded GT future (methods with
      an encoder); the mean predicted future length (all labels), the GT-oracle length (the variance stop
      of the history's own GT future followed by static frames), and against it per history the signed
      error of the mean own-label predicted length (frames, negative: stops early) and their Pearson
      correlation over the histories.
    label: tab:diagnostics
    filter: {ablation: both}
    rows: [dataset, methods]
    columns: [metrics]
    metrics: [acc, acc_gtlen, acc_own, acc_other, diag_acc_posterior, pred_len, oracle_len, len_err, len_corr]
    best_within: null
