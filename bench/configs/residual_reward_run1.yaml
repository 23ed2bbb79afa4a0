# decision 76, run 1: agv train nav --variant residual --steps 240000 --seed 0 --config bench/configs/residual_reward_run1.yaml
validation_episodes: 25  # the runs before run 5 validated on 25 episodes per layout
env:
  k_time: 0.2
  k_residual: 0.0
