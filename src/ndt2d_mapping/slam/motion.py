"""The motion prior of scan matching: how far the odometry (or, without odometry, a
constant velocity) may be trusted between two scans.  One home for the prediction, used
by the SLAM estimator and the localizer."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from .. import se2
from ..settings import check, knob


@dataclass(frozen=True)
class MotionConfig:
    """The odometry prediction's uncertainty (preset section ``motion``)."""

    stddev_xy: float = knob(0.03, "base standard deviation of a prediction ...", "m", gt=0)
    stddev_yaw: float = knob(math.radians(1.0), "... and of its heading", "rad", gt=0)
    xy_per_metre: float = knob(0.1, "sigma_xy grows by this times the distance moved", "m/m", ge=0)
    yaw_per_radian: float = knob(0.1, "sigma_yaw grows by this times the rotation ...", "rad/rad", ge=0)
    yaw_per_metre: float = knob(math.radians(2.0), "... plus this times the distance moved", "rad/m", ge=0)
    no_odometry_stddev_xy: float = knob(0.3, "without odometry (a laser-only log or bag): constant velocity, with "
                                        "this standard deviation ...", "m", gt=0)
    no_odometry_stddev_yaw: float = knob(math.radians(10.0), "... and this", "rad", gt=0)

    def validate(self) -> "MotionConfig":
        return check(self, "motion.")


def odometry_growth(config: MotionConfig, delta: np.ndarray) -> Tuple[float, float]:
    """(σ_xy, σ_yaw) the odometry's error grows by over the relative motion ``delta``
    (3,) (without the base standard deviations)."""
    distance, turn = math.hypot(delta[0], delta[1]), abs(delta[2])
    return config.xy_per_metre * distance, config.yaw_per_radian * turn + config.yaw_per_metre * distance


def predict(config: MotionConfig, last_pose: np.ndarray, last_odom: Optional[np.ndarray],
            odom: Optional[np.ndarray], velocity: Optional[Tuple[np.ndarray, float]] = None,
            elapsed: float = 0.0) -> Tuple[np.ndarray, float, float]:
    """(prediction (3,), σ_xy, σ_yaw) of the pose after ``last_pose``: moved by the
    odometry's motion from ``last_odom`` to ``odom``, or, without odometry, by the
    constant ``velocity`` (motion (3,) over its duration [s]) for ``elapsed`` s."""
    if odom is not None and last_odom is not None:
        delta = se2.between(last_odom, odom)
        grow_xy, grow_yaw = odometry_growth(config, delta)
        sxy, syaw = config.stddev_xy + grow_xy, config.stddev_yaw + grow_yaw
    else:
        delta = np.zeros(3)
        if velocity is not None:
            motion, dt = velocity
            delta = motion * (elapsed / dt) if dt > 0 else motion
        sxy, syaw = config.no_odometry_stddev_xy, config.no_odometry_stddev_yaw
    return se2.compose(last_pose, delta), sxy, syaw
