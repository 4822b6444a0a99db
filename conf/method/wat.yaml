# WAT (paper §3): CVAE with learned prior, weakly-supervised transitions, padding.
name: wat
model:
  _target_: wat.models.cvae.WAT
  backbone: ${backbone.net}
  weights: ${dataset.weights.${backbone.name}}   # {rec, smooth, last, kl}: λ per dataset and backbone
  smooth_length: 10        # L (official smooth_N)
  smooth_basis: 5          # M (official dct_n)
  smooth_squared: true     # paper eq. 4; the official code uses the non-squared norm (false)
  rec_reduction: ${dataset.rec_reduction}
