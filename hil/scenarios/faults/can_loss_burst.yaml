# Fault scenario 'can_loss_burst': agv1's bus loses every frame for 100 ms (a connector pulled and pushed back).
# Expected: PDO timeout and heartbeat loss onboard: FAULT with quick stop, the task FAILED with its load on agv1 (decision 47).
scenario:
  name: fault_can_loss_burst
  layout: small_warehouse
  vehicle: mx1
  seed: 11
  time_limit_s: 150
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P2}
  tasks:
    - {from: A2, to: C4, release_s: 0}
    - {from: C2, to: A4, release_s: 30}
  faults:
    - {at_s: 12, agv: agv1, fault: can_loss_burst, duration_s: 0.1}
