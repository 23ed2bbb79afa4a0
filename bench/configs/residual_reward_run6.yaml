# decision 76, run 6 (50 validation episodes per layout)
validation_episodes: 50
env:
  k_time: 0.2
  k_residual: 0.6
  k_hold: 0.5
