# Warehouse B (2.5 m aisles, 0.6 m deep shelves): two MX-1 carriers, six transport tasks between pick
# points of the west and east blocks.
scenario:
  name: warehouse_b
  layout: warehouse_b
  vehicle: mx1
  seed: 12
  time_limit_s: 600
  zenoh_latency_ms: 5
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P3}
  tasks:
    - {from: PW2, to: PE0, release_s: 0}
    - {from: PE2, to: PW0, release_s: 0}
    - {from: PW1, to: PE3, release_s: 20}
    - {from: PE1, to: PW3, release_s: 30}
    - {from: PW3, to: PE2, release_s: 45}
    - {from: PE0, to: PW1, release_s: 60}
