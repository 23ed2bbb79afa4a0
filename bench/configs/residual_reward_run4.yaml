# decision 76, run 4
env:
  k_time: 0.5
  k_residual: 0.2
