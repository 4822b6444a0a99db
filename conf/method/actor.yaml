# ACTOR (Petrovich et al., ICCV 2021) with its transformer decoder conditioned on the history (WAT paper
# Sec. 4.2; docs/baselines.md, "ACTOR adaptation", option A: memory = [z + b_a; history tokens]).
# ACTOR: d 256, 4 heads, 8 layers, ff 1024, dropout 0.1, GELU, lambda_kl 1e-5 (KL summed), AdamW 1e-4;
# small defaults for the embedded data.
name: actor
# Train on WAT's pseudo-transition pairs (docs/baselines.md, "Pseudo-transition pairs"); false forces
# dataset.sampler.weakly_sup off.
train_on_pseudo_transitions: true
lr: ${dataset.lr.transformer}   # WAT's transformer lr (docs/baselines.md, "Shared settings"); ACTOR used 1e-4
stop: null                   # evaluation stop: the variance criterion of eq. 8
model:
  _target_: baselines.actor.ACTOR
  n_features: ${dataset.n_features}
  n_action: ${wat_len:${dataset.actions}}
  d_model: 64                # also the latent size
  n_head: 4
  n_layer: 2                 # encoder and decoder layers each
  n_layer_history: 1         # history encoder (the adaptation)
  d_ff: 128
  dropout: 0.1
  max_len: 1024              # positional-encoding table (>= t_his + horizon)
  weights: {rec: 1.0, kl: 1.0e-5}   # rec = per-dim masked MSE (ACTOR's); kl summed over the batch (ACTOR's)
  rec_reduction: ${dataset.rec_reduction}
