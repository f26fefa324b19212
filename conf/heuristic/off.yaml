# @package model
# (x, y) only; without a cost the first sample (a random draw, as NoMaD) is taken.
heuristic: false
ranking: first
