# Root config of `python -m wat.run`. Every default lives in the option files of these groups.
defaults:
  - dataset: synthetic
  - paths: default
  - _self_

seed: 0
