# Paper Fig. 3b: ACTOR-style distribution tokens, decoder on the history padded with its last pose,
# z and the action injected by pseudo self-attention. Official draft: d 256, 4 heads, 8 layers, FFN 1024;
# small defaults for the embedded data.
name: transformer
net:
  _target_: wat.models.backbones.transformer.TransformerBackbone
  n_features: ${dataset.n_features}
  n_action: ${wat_len:${dataset.actions}}
  nz: 64
  d_model: 64
  n_head: 4
  n_layer: 2
  d_ff: 128
  dropout: 0.1
  max_len: 1024
