# decision 76, run 5 (50 validation episodes per layout)
validation_episodes: 50
env:
  k_time: 0.2
  k_residual: 1.5
