# Fault scenario 'marker_misread': agv1's floor-marker reader reports code 999 for its next 3 reads.
# Expected: the reads are in the log; a code that is not on the map is rejected onboard.
scenario:
  name: fault_marker_misread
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
    - {at_s: 8, agv: agv1, fault: marker_misread, count: 3, wrong_id: 999}
