"""What the synthetic test bags share: message times per sensor and the odometry of a straight drive."""

from __future__ import annotations

import math


def ticks(t0: float, duration: float, hz: float, kind: str, offset: float = 0.0, closed: bool = True) -> list[tuple[float, str]]:
    """``(time, kind)`` of a sensor publishing at ``hz`` from ``t0 + offset``; ``closed`` adds the tick at the end."""
    n = int(duration * hz) + (1 if closed else 0)
    return [(t0 + i / hz + offset, kind) for i in range(n)]


def write_straight_odometry(bw, topic: str, ns: int, rel: float, heading: float, speed: float,
                            quat: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """Write the odometry ``rel`` seconds into a drive straight along world yaw ``heading`` at ``speed``;
    returns the position written."""
    d = speed * rel
    pos = (d * math.cos(heading), d * math.sin(heading), 0.0)
    bw.write_odometry(topic, ns, pos, quat, (speed, 0.0, 0.0), (0.0, 0.0, 0.0))
    return pos
