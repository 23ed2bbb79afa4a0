# Localization benchmark (issue 4): one MX-1 drives ten minutes of transport through warehouse A,
# across its wet patch (mu 0.15 on the central lane) and two oil patches laid at the start (mu 0.05:
# the wheels slip whenever it speeds up or slows down on them). bench/localization_benchmark.py runs
# it with shadow estimators, so odometry alone, the EKF on odometry and gyro, and the full EKF with
# floor codes are compared against ground truth in one run.
scenario:
  name: localization_a
  layout: warehouse_a
  vehicle: mx1
  seed: 21
  time_limit_s: 600
  agvs:
    - {serial: agv1, start_node: P2}
  tasks:
    - {from: PW1, to: PE2, release_s: 0}
    - {from: PE2, to: ST, release_s: 0}
    - {from: ST, to: PW3, release_s: 0}
    - {from: PW3, to: PE0, release_s: 0}
    - {from: PE0, to: PW2, release_s: 0}
    - {from: PW2, to: PE3, release_s: 0}
    - {from: PE3, to: PW0, release_s: 0}
    - {from: PW0, to: PE1, release_s: 0}
    - {from: PE1, to: ST, release_s: 0}
    - {from: ST, to: PW1, release_s: 0}
    - {from: PW1, to: PE2, release_s: 0}
    - {from: PE2, to: PW3, release_s: 0}
    - {from: PW1, to: PE2, release_s: 300}
    - {from: PE2, to: ST, release_s: 300}
    - {from: ST, to: PW3, release_s: 300}
    - {from: PW3, to: PE0, release_s: 300}
    - {from: PE0, to: PW2, release_s: 300}
    - {from: PW2, to: PE3, release_s: 300}
    - {from: PE3, to: PW0, release_s: 300}
    - {from: PW0, to: PE1, release_s: 300}
    - {from: PE1, to: ST, release_s: 300}
    - {from: ST, to: PW1, release_s: 300}
    - {from: PW1, to: PE2, release_s: 300}
    - {from: PE2, to: PW3, release_s: 300}
  faults:
    - {at_s: 0, fault: slippery_patch, min: [9.0, 13.6], max: [11.0, 14.8], friction_coefficient: 0.05}
    - {at_s: 0, fault: slippery_patch, min: [14.0, 5.2], max: [15.0, 9.0], friction_coefficient: 0.05}
