# Warehouse A at the seed-002 evaluation density: the default tasks among five pedestrians who walk
# between the pick points under the social force model and keep clear of the carriers.
scenario:
  name: warehouse_a_crowd
  layout: warehouse_a
  vehicle: mx1
  seed: 7
  time_limit_s: 600
  zenoh_latency_ms: 5
  agvs:
    - {serial: agv1, start_node: P1}
    - {serial: agv2, start_node: P3}
  tasks:
    - {from: PW1, to: PE2, release_s: 0}
    - {from: PE0, to: PW2, release_s: 0}
    - {from: PW3, to: ST, release_s: 20}
    - {from: PE1, to: PW0, release_s: 30}
    - {from: ST, to: PE3, release_s: 45}
    - {from: PW2, to: PE1, release_s: 60}
  pedestrians: {count: 5}
