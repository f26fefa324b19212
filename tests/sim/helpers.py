"""Tiny recording settings for bag tests."""

FAST_REC = {
    "world.half_extent": 10.0,
    "sensors.rgb.width": 64, "sensors.rgb.height": 48,
    "sensors.thermal.width": 64, "sensors.thermal.height": 48,
    "sensors.lidar.points_per_scan": 1000,
}
