# The learned local planner in the lockstep SIL (issue 5, onboard/nav_node.py): one AGV, one short task
# on the south aisle, driven between route nodes by the shipped holonomic SAC policy (under-trained:
# the run checks the node's rate, budget and telemetry, not that the task succeeds).
scenario:
  name: nav_policy_smoke
  layout: small_warehouse
  vehicle: mx1
  seed: 3
  time_limit_s: 60
  agvs:
    - {serial: agv1, start_node: P1}
  tasks:
    - {from: A2, to: B2, release_s: 0}
  navigation: {mode: policy, weights: nav_sac_holonomic, budget_ms: 100}
