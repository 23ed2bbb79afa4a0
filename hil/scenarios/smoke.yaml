# A short scenario for tests and quick checks: two AGVs, two short tasks on the south aisle.
scenario:
  name: smoke
  layout: small_warehouse
  vehicle: mx1
  seed: 3
  time_limit_s: 120
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P2}
  tasks:
    - {from: A2, to: B2, release_s: 0}
    - {from: A4, to: B4, release_s: 1}
