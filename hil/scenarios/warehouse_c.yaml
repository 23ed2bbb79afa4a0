# Warehouse C (shelves at 45 degrees): two MX-1 carriers, six transport tasks between the pick points of
# the diagonal aisles and the staging area; the vehicles hold heading 45 degrees throughout.
scenario:
  name: warehouse_c
  layout: warehouse_c
  vehicle: mx1
  seed: 13
  time_limit_s: 600
  zenoh_latency_ms: 5
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P3}
  tasks:
    - {from: b1, to: d2, release_s: 0}
    - {from: d1, to: b2, release_s: 0}
    - {from: b3, to: d0, release_s: 20}
    - {from: d3, to: b0, release_s: 30}
    - {from: b0, to: ST, release_s: 45}
    - {from: ST, to: d1, release_s: 60}
