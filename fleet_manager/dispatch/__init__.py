"""Dispatch strategies and the discrete-event model of seed 000's shop floor that trains and evaluates them.

`shop_floor` holds the paper's layout and parameters, `energy` its energy model and state-of-charge
prediction, `des` the simulator, `strategies` the DispatchStrategy protocol and the heuristics,
`id3qn` the learned dispatcher (`agv train dispatch`), `evaluate` the scenario table of `agv eval dispatch`.
"""
