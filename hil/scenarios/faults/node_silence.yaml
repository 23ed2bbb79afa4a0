# Fault scenario 'node_silence': agv1's rear-right drive goes silent (a dead transceiver) for 3 s.
# Expected: onboard sees the heartbeat and PDOs stop (FAULT, latched), the task FAILED with its load on agv1 (decision 47).
scenario:
  name: fault_node_silence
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
    - {at_s: 12, agv: agv1, fault: node_silence, node: rear_right, duration_s: 3}
