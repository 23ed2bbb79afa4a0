# Fault scenario 'can_error_frames': 50 frames on agv1's bus are destroyed by error frames and retransmitted.
# Expected: the retransmissions add latency; nothing is lost, the run goes on.
scenario:
  name: fault_can_error_frames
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
    - {at_s: 10, agv: agv1, fault: can_error_frames, count: 50}
