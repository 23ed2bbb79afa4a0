# decision 76, run 2
env:
  k_time: 0.2
  k_residual: 0.2
