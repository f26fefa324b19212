# @package model
# The diffusion head models (x, y, c) per waypoint and candidates are ranked by predicted cost.
heuristic: true
ranking: cost
