# decision 76, run 1: agv train nav --variant residual --steps 240000 --seed 0 --config bench/configs/residual_reward_run1.yaml
env:
  k_time: 0.2
  k_residual: 0.0
