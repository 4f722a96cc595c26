"""The motion prior of scan matching: how far the odometry (or, without odometry, a
constant velocity) may be trusted between two scans.  One home for the prediction, used
by the SLAM estimator and the localizer.

The prior's width is learnt from the data (:class:`MotionPrior`): the configured
coefficients are a floor, and two scale factors (translation, heading) follow the
innovations of the matches - how far each trusted match moved the prediction, in units
of the floor - as a robust running mean of their squares.  Odometry far worse than the
floor (a slipping wheel, another error model) widens the prior and with it the search
window; good odometry keeps it at the floor.  A user does not pick an error model."""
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
    no_odometry_alternative_weight: float = knob(0.7, "... and, besides, the hypotheses of the last step once "
                                                 "more and of standing still, with this prior weight against the "
                                                 "constant velocity's 1 (a tie goes to the constant velocity)",
                                                 gt=0, le=1)
    no_odometry_window_yaw: float = knob(math.pi, "... and the search covers at least this heading either side "
                                         "(between two scans of a log thinned by distance a robot may have turned "
                                         "any amount)", "rad", gt=0, le=math.pi)
    adaptive: bool = knob(True, "learn the prior's width from the matches' innovations (the coefficients above "
                          "are then its floor)")
    initial_scale: float = knob(3.0, "the learnt width starts at this times the floor (wide: nothing is known of "
                                "the odometry yet)", ge=1)
    max_scale: float = knob(30.0, "... and never exceeds this times it", ge=1)
    learning_rate: float = knob(0.05, "weight of each new innovation in the running mean (about 1/rate matches of "
                                "memory)", gt=0, le=1)

    def check(self) -> None:
        from ..errors import ConfigError

        if self.initial_scale > self.max_scale:
            raise ConfigError("parameter '@initial_scale' ({}) must not exceed '@max_scale' ({})".format(
                self.initial_scale, self.max_scale))

    def validate(self) -> "MotionConfig":
        return check(self, "motion.")


# Below this translation, the direction of a step is the odometry's own jitter, not a turn.
TURN_TRANSLATION = 0.05     # m


def turning(delta: np.ndarray) -> float:
    """How much a step of relative motion ``delta`` (3,) turns [rad]: the odometry motion
    model's rotations (Thrun, Burgard, Fox ch. 5.4) - towards the direction of travel
    (δrot1), then to the final heading (δrot2) - |δrot1| + |δrot2|, blended in over the
    first ``TURN_TRANSLATION`` of translation (a robot turning on the spot while it creeps
    a few centimetres sideways turns twice, in wheel terms; a still robot's jitter does
    not); |Δθ| when it barely moves.  Odometry errs with how much the wheels turned, so the
    prior's heading deviation grows with this, not with the net change of heading alone."""
    distance, net = math.hypot(delta[0], delta[1]), abs(math.remainder(delta[2], 2 * math.pi))
    if distance <= 0.0:
        return net
    first = math.atan2(delta[1], delta[0])
    if abs(first) > math.pi / 2:          # driving backwards: the rotations to the reversed direction
        first = math.remainder(first + math.pi, 2 * math.pi)
    second = math.remainder(delta[2] - first, 2 * math.pi)
    blend = min(1.0, distance / TURN_TRANSLATION)
    return (1.0 - blend) * net + blend * (abs(first) + abs(second))


def odometry_growth(config: MotionConfig, delta: np.ndarray) -> Tuple[float, float]:
    """(σ_xy, σ_yaw) the odometry's error grows by over the relative motion ``delta``
    (3,) (without the base standard deviations)."""
    distance = math.hypot(delta[0], delta[1])
    return config.xy_per_metre * distance, config.yaw_per_radian * turning(delta) + config.yaw_per_metre * distance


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


def no_odometry_hypotheses(last_pose: np.ndarray, prediction: np.ndarray,
                           velocity: Optional[Tuple[np.ndarray, float]], sxy: float, syaw: float):
    """Without odometry, the other hypotheses of the motion besides ``prediction`` (the
    constant velocity over the time elapsed): the last step once more (a log thinned by
    distance, whose scans are a step, not a time, apart; a bag whose scans were dropped)
    and standing still (a robot that stopped, or turns on the spot) - each unless within
    (``sxy``, ``syaw``) of one before it.  The search covers each, and their max-mixture
    is the prior (registration.register)."""
    candidates = [se2.compose(last_pose, velocity[0])] if velocity is not None else []
    candidates.append(np.asarray(last_pose, dtype=float).copy())
    kept = [np.asarray(prediction, dtype=float)]
    for pose in candidates:
        if all(se2.distance(pose, other) >= sxy or se2.angle_difference(pose, other) >= syaw for other in kept):
            kept.append(pose)
    return kept[1:]


class MotionPrior:
    """The prediction and its (learnt) uncertainty between two scans (module docstring)."""

    def __init__(self, config: MotionConfig):
        self.config = config
        start = config.initial_scale if config.adaptive else 1.0
        # squared scale factors (translation, heading), with odometry and without
        self.scale2 = {True: np.array([start * start] * 2), False: np.array([start * start] * 2)}
        self.updates = {True: 0, False: 0}

    def scales(self, odometry: bool) -> np.ndarray:
        """(translation, heading) factors on the floor's standard deviations."""
        return np.sqrt(self.scale2[odometry])

    def predict(self, last_pose: np.ndarray, last_odom: Optional[np.ndarray], odom: Optional[np.ndarray],
                velocity: Optional[Tuple[np.ndarray, float]] = None, elapsed: float = 0.0):
        """(prediction (3,), σ_xy, σ_yaw, the floor's (σ_xy, σ_yaw)) (see :func:`predict`)."""
        prediction, sxy, syaw = predict(self.config, last_pose, last_odom, odom, velocity, elapsed)
        scale = self.scales(odom is not None and last_odom is not None)
        return prediction, sxy * scale[0], syaw * scale[1], (sxy, syaw)

    def learn(self, prediction: np.ndarray, matched: np.ndarray, floor: Tuple[float, float], odometry: bool) -> None:
        """A trusted match at ``matched`` of a scan predicted at ``prediction`` with the
        floor's standard deviations ``floor``: the running mean of the innovations'
        squares (in floor units) moves towards it; an innovation beyond 3 times the
        current width counts as 3 times (one wrong match moves it little)."""
        config = self.config
        if not config.adaptive:
            return
        e = se2.between(prediction, matched)
        observed = np.array([(e[0] * e[0] + e[1] * e[1]) / 2.0 / (floor[0] * floor[0]),
                             e[2] * e[2] / (floor[1] * floor[1])])
        current = self.scale2[odometry]
        observed = np.minimum(observed, 9.0 * current)
        rate = max(config.learning_rate, 1.0 / (self.updates[odometry] + 2))   # the first ones count more
        updated = (1.0 - rate) * current + rate * observed
        self.scale2[odometry] = np.clip(updated, 1.0, config.max_scale * config.max_scale)
        self.updates[odometry] += 1
