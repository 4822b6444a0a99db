# `python -m reports.claims`: each qualitative claim the paper's text makes about Tables 2-6, checked on
# the runs of an experiment (docs/claims.md). A claim is one or more comparisons `a <relation> b` of one
# metric between two groups of runs (tags: dataset, method, backbone, ablation), paired by training seed:
#   relation ">" / "<": a above / below factor × b + offset (`factor` 1, `offset` 0 unless given: a < 0.5 b is
#   "less than half", a > b - 10 "not more than 10 below");
#   relation "~": |a - b| <= `tol` (stability).
# Verdict per comparison: "holds" when every training seed satisfies it, "does not hold" when none does,
# "mixed" otherwise. `metric_b` compares another metric of the same runs (Table 4's steps).
claims:
  - id: wat_beats_baselines
    source: "Table 2: our approach outperforms the baselines on almost all metrics"
    metric: acc
    relation: ">"
    a: {method: wat, backbone: rnn, ablation: both}
    b:
      - {method: act2mot, ablation: both}
      - {method: dlow, ablation: both}
      - {method: actor, ablation: both}
  - id: wat_tran_beats_baselines
    source: "Table 2: based on either RNNs or Transformers, our approach outperforms the baselines"
    metric: acc
    relation: ">"
    a: {method: wat, backbone: transformer, ablation: both}
    b:
      - {method: act2mot, ablation: both}
      - {method: dlow, ablation: both}
      - {method: actor, ablation: both}
  - id: rnn_beats_transformer
    source: "Table 2: in general, the RNN-based model performs better than the Transformer-based one"
    metric: acc
    relation: ">"
    a: {method: wat, backbone: rnn, ablation: both}
    b: [{method: wat, backbone: transformer, ablation: both}]
  - id: sequence_stable
    source: "Table 4: our model achieves stable performance at each prediction step (Acc of step 5 not more than 10 points below step 1)"
    metric: step5_acc
    metric_b: step1_acc
    relation: ">"
    offset: -10.0
    a: {method: wat, backbone: rnn, ablation: both}
    b: [{method: wat, backbone: rnn, ablation: both}]
  - id: both_best_acc
    source: "Table 5: the model with both components achieves the best performance (Acc)"
    metric: acc
    relation: ">"
    a: {method: wat, ablation: both, backbone: rnn}
    b:
      - {method: wat, ablation: no_padding, backbone: rnn}
      - {method: wat, ablation: no_weakly_sup, backbone: rnn}
  - id: both_best_acc_tran
    source: "Table 5: ... for both temporal encoding structures (Transformer, Acc)"
    metric: acc
    relation: ">"
    a: {method: wat, ablation: both, backbone: transformer}
    b:
      - {method: wat, ablation: no_padding, backbone: transformer}
      - {method: wat, ablation: no_weakly_sup, backbone: transformer}
  - id: no_padding_does_not_stop
    # the paper (Sec. 4.4, Fig. 5b): without padding the trajectories are occasionally unstable (RNN) or do
    # not converge to a static pose (Transformer); the second is the one a metric measures
    source: "Fig. 5b: without padding the Transformer-based model's trajectories do not converge to a static pose (share of samples that stop before the horizon)"
    metric: stopped
    relation: ">"
    a: {method: wat, ablation: both, backbone: transformer}
    b: [{method: wat, ablation: no_padding, backbone: transformer}]
  - id: no_weakly_sup_less_diverse
    source: "Table 5: without weakly-sup the models often fail to produce diverse future motions (Div_w)"
    metric: div_w
    relation: ">"
    a: {method: wat, ablation: both, backbone: rnn}
    b: [{method: wat, ablation: no_weakly_sup, backbone: rnn}]
  - id: no_weakly_sup_less_diverse_tran
    source: "Table 5: ... the same for the Transformer-based model (Div_w)"
    metric: div_w
    relation: ">"
    a: {method: wat, ablation: both, backbone: transformer}
    b: [{method: wat, ablation: no_weakly_sup, backbone: transformer}]
  - id: no_weakly_sup_tran_collapses
    source: "Table 5: without weakly-sup the Transformer-based model suffers from mode collapse (Div below half of w/ both)"
    metric: div
    relation: "<"
    factor: 0.5
    a: {method: wat, ablation: no_weakly_sup, backbone: transformer}
    b: [{method: wat, ablation: both, backbone: transformer}]
  - id: weakly_sup_beats_gt_transi
    source: "Table 6: using the few ground-truth transitions alone is ineffective; weakly-sup is better (Acc)"
    metric: acc
    relation: ">"
    a: {method: wat, ablation: both, backbone: rnn}
    b: [{method: wat, ablation: gt_transi, backbone: rnn}]
  - id: weakly_sup_beats_gt_transi_tran
    source: "Table 6: the same for the Transformer-based model (Acc)"
    metric: acc
    relation: ">"
    a: {method: wat, ablation: both, backbone: transformer}
    b: [{method: wat, ablation: gt_transi, backbone: transformer}]
