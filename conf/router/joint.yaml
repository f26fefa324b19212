# @package model.fusion
# One joint router for every token (Table IV "Joint router").
router: joint
