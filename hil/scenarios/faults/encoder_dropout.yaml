# Fault scenario 'encoder_dropout': agv1's rear-left encoder signal freezes for 0.5 s while driving.
# Expected: the drive detects the lost feedback (EMCY, FAULT), onboard FAULT, the task FAILED with its load on agv1 (decision 47).
scenario:
  name: fault_encoder_dropout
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
    - {at_s: 12, agv: agv1, fault: encoder_dropout, drive: rear_left, duration_s: 0.5}
