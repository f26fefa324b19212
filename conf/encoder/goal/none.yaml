# @package model
# No goal token: exploration only.
goal: null
