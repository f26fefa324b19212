# @package _global_
# MAMMOTH (Table I last row, Table IV "Ours"): the defaults.
experiment_name: mammoth
