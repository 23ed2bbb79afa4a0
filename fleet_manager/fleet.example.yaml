# Fleet manager daemon: python -m fleet_manager.daemon fleet_manager/fleet.example.yaml
# Relative paths are resolved against this file's folder.
daemon:
  layout_path: ../hil/layouts/small_warehouse.yaml
  db_path: ../runs/fleet/tasks.sqlite  # SQLite (WAL); tasks survive a restart of the daemon
  listen: ["tcp/127.0.0.1:7447"]       # the AGVs (and `agv` clients) connect here
  connect: []
  rate_hz: 10.0                        # fleet manager steps per second
fleet:
  dispatcher: nearest_idle
  max_speed_m_s: 1.0                   # maxSpeed on every order edge
  order_timeout_s: 600.0               # an unfinished order is given up (and its task requeued) after this
  state_timeout_s: 5.0                 # a vehicle whose last state is older gets no new order
  order_ack_timeout_s: 5.0             # an order the vehicle's states do not show by then counts as lost
  max_attempts: 3                      # orders per task before it is marked FAILED
  base_nodes: 3                        # nodes released past the vehicle's node; the rest is the horizon
  hazard_separation_hops: 2            # a hazardous load keeps other routed vehicles this many hops away
  # hazard_separation_m: 4.0           # ... or this far along the lanes (replaces the hops)
  deadlock_wait_s: 2.0                 # standing vehicles waiting on each other this long: a deadlock
  reroute_after_s: 5.0                 # held up this long by an idle vehicle: routed around it
  # manufacturer_filter: acme          # only vehicles of this manufacturer
  # auto_resume: {}                  # resume vehicles latched by communication faults (decision 77); or:
  # auto_resume:
  #   errors:                        # a FATAL error is resumed only if it matches one of these
  #     - {type: pdoTimeout}
  #     - {type: driveFault, description_contains: "EMCY 0x8A00"}   # a drive's SYNC watchdog
  #   after_s: 1.0                   # FATAL this long before the first resume
  #   retry_s: 2.0                   # a refused resume is asked again after this
  #   give_up_after_s: 20.0          # then the order is given up (and the task requeued) as without it
  #   max_per_hour: 10               # faults of one vehicle resumed in any hour
