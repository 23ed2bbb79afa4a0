"""VDA 5050 fleet manager: task store, road graph, traffic rule, dispatch and the real-time daemon.

`manager.FleetManager` is the deterministic, step-driven core (used in-process by the lockstep bench);
`daemon.run_daemon` wraps it in a real-time loop with Zenoh queryables for task submission.
"""
