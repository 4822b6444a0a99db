# Evaluation protocol (paper §4.2; official: 50 histories per action, K = 10, eval seeds [26, 86, 2, 55, 75]).
k: 10
histories_per_action: 20
seeds: [26, 86, 2, 55, 75]
batch_histories: 5
dtw_backend: exact          # exact | fastdtw
chain_steps: 5              # Table 4: 5-action recursions (0 disables)
chain_histories_per_action: 5
fid_mode: paper             # paper: non-centred second moments (official) | standard: centred covariances
