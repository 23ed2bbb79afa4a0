# Fault scenario 'onboard_group_delay': agv1's navigation group takes 20 ms longer on the wall clock
# for 2 s (a slow node: `agv profile compare` must catch it against a run without the fault).
# Expected: agv1's navigation execution time reaches 20 ms; in lockstep nothing else changes (the
# simulated clock waits), so the vehicles' paths are those of the run without the fault.
scenario:
  name: fault_onboard_group_delay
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
    - {at_s: 2, agv: agv1, fault: onboard_group_delay, group: navigation, delay_ms: 20, duration_s: 2}
