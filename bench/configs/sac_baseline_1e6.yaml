# The pure SAC baselines at the seed's 1e6 environment steps (its reward, its hyper-parameters but one
# update per 4 transitions), no wall cap; the best of ten validations ships (the curve degrades late).
steps: 1000000
max_wall_s: null
validate_every: 100000
validation_episodes: 25
