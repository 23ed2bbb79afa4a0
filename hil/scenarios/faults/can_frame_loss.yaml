# Fault scenario 'can_frame_loss': agv1's bus loses 2 % of its frames for 20 s (a bad connector).
# Expected: lost sensor samples and incomplete scans are counted onboard (the log sums them up each
# second); two heartbeats of one drive lost in a row fault the vehicle (quick stop, latched), scans
# missing for 250 ms stop it until they are back (a STOP, then the field's restart delay).
scenario:
  name: fault_can_frame_loss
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
    - {at_s: 8, agv: agv1, fault: can_frame_loss, rate: 0.02, duration_s: 20}
