# decision 76, run 4
validation_episodes: 25  # the runs before run 5 validated on 25 episodes per layout
env:
  k_time: 0.5
  k_residual: 0.2
