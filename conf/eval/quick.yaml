# A tiny protocol for tests.
k: 3
histories_per_action: 2
seeds: [26]
batch_histories: 2
dtw_backend: exact
chain_steps: 2
chain_histories_per_action: 1
fid_mode: paper
figure_samples: 2
