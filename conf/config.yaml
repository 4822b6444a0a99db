# Root config of `python -m wat.run`. Every default lives in the option files of these groups.
defaults:
  - dataset: synthetic
  - method: wat
  - backbone: rnn
  - ablation: both
  - trainer: default
  - eval: default
  - tracking: mlflow
  - paths: default
  - preset: paper          # preset=official: the released code's settings (conf/preset/official.yaml)
  - _self_

seed: 0

hydra:
  run:
    dir: ${paths.output_dir}/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: ${paths.output_dir}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    mlflow_parent:
      _target_: wat.tracking.MultirunParentCallback
