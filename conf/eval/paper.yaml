# The official protocol size: 50 histories per action, every label, K = 10, seeds [26, 86, 2, 55, 75].
defaults: [default]
histories_per_action: 50
chain_histories_per_action: 10
