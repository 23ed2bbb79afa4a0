# Fault scenario 'drive_fault': agv1's front-left drive trips on over-current while it carries its load through the B-C cross aisle.
# Expected: EMCY and CiA 402 FAULT, onboard FAULT (driveFault); the load is on agv1, so the fleet manager
# fails the task, saying so, for an operator to recover the load (decision 47), and sends no one to the
# empty pick. agv2 does the second task.
scenario:
  name: fault_drive_fault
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
    - {at_s: 12, agv: agv1, fault: drive_fault, drive: front_left, kind: overcurrent}
