# decision 76, run 2
validation_episodes: 25  # the runs before run 5 validated on 25 episodes per layout
env:
  k_time: 0.2
  k_residual: 0.2
