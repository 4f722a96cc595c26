"""The package's one vocabulary of odometry error, and the models that make drifting
odometry from a true trajectory: raw CARMEN logs from corrected ones (the core of
``corrupt_odometry``) and the simulator's wheel noise (``sim.config``).  numpy only, no
rospy.

**Levels** (:data:`LEVELS`: ``none``, ``low``, ``moderate``, ``bad``; ``ideal`` and
``realistic`` are accepted as aliases of ``none`` and ``moderate``, :data:`ALIASES`).
Each level states its numbers once, in a frozen :class:`OdometryDrift`:

- systematic: a **distance scale error** s (a wheel radius the odometry gets wrong:
  every distance is (1 + s) times the true one) and a **yaw drift** b, rad per metre
  driven, positive to the left (one wheel assumed larger than the other: UMBmark's
  type A error);
- random: σ_t, m/√m, the spread of the distance after 1 m (each axis); σ_θr, rad/√rad,
  of the heading after turning 1 rad; σ_θd, rad/√m, of the heading after driving 1 m.
  Variances grow with the motion, so the spread after a path does not depend on how
  finely it was cut into steps (after L metres √L times the per-metre figure).

Applied to a log (:meth:`OdometryDrift.corrupt`), per step between consecutive scans:
the true motion of the robot's centre δ = (dx, dy, dθ) in its own frame
(:func:`ndt2d_mapping.se2.between`), of length d = ‖(dx, dy)‖ [m], is reported as

    translation' = (1 + s) · (dx, dy) + n_t,   n_t ~ N(0, σ_t² · d · I₂)
    rotation'    = dθ + b · d + n_θ,           n_θ ~ N(0, σ_θr² · |dθ| + σ_θd² · d)

and the odometry pose is the composition of these steps from the true start; nothing
at all changes while the robot stands still.  The simulator derives its wheel-level
noise from the same numbers (:meth:`OdometryDrift.wheel_noise`): wheel radius error =
s, right-vs-left radius mismatch = b · wheel separation, per-wheel slip = √2 · σ_t
(the slip of two independent wheels gives the centre's distance σ_t per √m); its
random heading error then comes from the slip (2·σ_t / separation per √m driven), not
from σ_θr and σ_θd.

**The odometry motion model of Probabilistic Robotics** (Thrun, Burgard, Fox 2005,
ch. 5.4, ``sample_motion_model_odometry``, Table 5.6): :class:`OdometryMotionModel`,
settings :data:`PR_MODELS` (``pr_moderate``, ``pr_bad``) or any α.  A step is split
into a turn, a straight line and a turn, δrot1 = atan2(dy, dx), δtrans = ‖(dx, dy)‖,
δrot2 = dθ − δrot1 (:func:`odometry_increments`), each reported with zero-mean normal
noise ε(v) of *variance* v (the book's convention):

    δ̂rot1  = δrot1 − ε(α1·δrot1² + α2·δtrans²)
    δ̂trans = (1 + s)·δtrans − ε(α3·δtrans² + α4·(δrot1² + δrot2²))
    δ̂rot2  = δrot2 + b·|δtrans| − ε(α1·δrot2² + α2·δtrans²)

with a distance scale error s and a yaw bias b (rad per metre driven) added to the
book's model.  Driving backwards (|δrot1| > 90°) the book's formula would see a 180°
turn: δrot1 is taken towards the reversed heading and δtrans negative (as the book's
errata and most implementations do); a step shorter than 1 mm has no direction, so
δrot1 counts as 0 (and δrot2 as dθ) in the variances.  Unlike the drift model the
variances grow with the *square* of each step, so the noise depends on the spacing of
the scans.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import se2

DEFAULT_WHEEL_SEPARATION = 0.34   # m, urdf/myrobot.xacro's axle (the simulator reads its own robot's)


@dataclass(frozen=True)
class OdometryDrift:
    """One level of odometry error (see the module docstring for the model)."""

    name: str
    distance_scale_error: float         # fraction: odometry distance = (1 + this) × true distance
    yaw_drift: float                    # rad per metre driven, + = to the left
    translation_noise: float            # m/√m: σ per axis of the random translation error after 1 m
    rotation_noise_per_rotation: float  # rad/√rad: σ of the random heading error after turning 1 rad
    rotation_noise_per_distance: float  # rad/√m: σ of the random heading error after driving 1 m

    model = "drift"

    def __post_init__(self):
        for key in ("translation_noise", "rotation_noise_per_rotation", "rotation_noise_per_distance"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError("OdometryDrift.{} must be a non-negative number, got {!r}".format(key, value))
        for key in ("distance_scale_error", "yaw_drift"):
            if not math.isfinite(getattr(self, key)):
                raise ValueError("OdometryDrift.{} must be finite".format(key))
        if not self.distance_scale_error > -1:
            raise ValueError("OdometryDrift.distance_scale_error must exceed -1 (a positive scale)")

    def describe(self) -> str:
        """The level's numbers in the units people quote them in."""
        return ("odometry level '{}': distance scale error {:+.1%}, yaw drift {:+.2f} deg/m, random translation "
                "sigma {:.4f} m per sqrt(m) driven (each axis), random heading sigma {:.2f} deg per sqrt(rad) turned "
                "and {:.2f} deg per sqrt(m) driven".format(
                    self.name, self.distance_scale_error, math.degrees(self.yaw_drift), self.translation_noise,
                    math.degrees(self.rotation_noise_per_rotation), math.degrees(self.rotation_noise_per_distance)))

    def as_dict(self) -> Dict[str, object]:
        return {"level": self.name, "model": self.model, "distance_scale_error": self.distance_scale_error,
                "yaw_drift_deg_per_m": math.degrees(self.yaw_drift), "translation_noise_m_per_sqrt_m": self.translation_noise,
                "rotation_noise_deg_per_sqrt_rad": math.degrees(self.rotation_noise_per_rotation),
                "rotation_noise_deg_per_sqrt_m": math.degrees(self.rotation_noise_per_distance)}

    def wheel_noise(self, wheel_separation: float = DEFAULT_WHEEL_SEPARATION) -> Dict[str, float]:
        """The simulator's wheel-level noise for this level (``sim.config.OdometryNoise``'s
        fields): ``scale_error`` = s; ``radius_mismatch`` = b · ``wheel_separation`` [m]
        (the right wheel's assumed radius relative to the left's, minus 1: it turns the
        odometry by mismatch / separation rad per metre); ``wheel_slip_stddev`` = √2 · σ_t
        [m/√m per wheel] (two independent wheels: the centre's distance then spreads by σ_t
        per √m); ``yaw_drift`` 0 (the mismatch is the drift)."""
        if not (math.isfinite(wheel_separation) and wheel_separation > 0):
            raise ValueError("wheel_separation must be a positive number of metres, got {!r}".format(wheel_separation))
        return {"wheel_slip_stddev": math.sqrt(2.0) * self.translation_noise, "yaw_drift": 0.0,
                "scale_error": self.distance_scale_error, "radius_mismatch": self.yaw_drift * wheel_separation}

    def corrupt(self, motions, rng: np.random.Generator) -> np.ndarray:
        """The odometry's version of true relative motions ``motions`` (…, 3) (dx, dy [m] in
        the robot's frame at the step's start, dθ [rad]).  Draws exactly ``motions.size``
        standard normals from ``rng`` (in the order of ``motions``)."""
        motions = se2.as_pose(motions)
        draws = rng.standard_normal(motions.shape)
        distance = np.hypot(motions[..., 0], motions[..., 1])
        rotation = np.abs(motions[..., 2])
        translation_sigma = self.translation_noise * np.sqrt(distance)
        rotation_sigma = np.sqrt(self.rotation_noise_per_rotation ** 2 * rotation
                                 + self.rotation_noise_per_distance ** 2 * distance)
        scale = 1.0 + self.distance_scale_error
        return np.stack([scale * motions[..., 0] + translation_sigma * draws[..., 0],
                         scale * motions[..., 1] + translation_sigma * draws[..., 1],
                         se2.wrap(motions[..., 2] + self.yaw_drift * distance + rotation_sigma * draws[..., 2])], -1)


# The levels.  moderate is wheel odometry on a good floor (Borenstein & Feng's UMBmark
# figures for uncalibrated differential drives are of this order): 1.5 % of distance and
# 0.84°/m of heading (a 0.5 % radius difference on the simulator's 0.34 m axle), little
# random slip; bad is about three times each (a worn or slipping wheel, a carpet); low a
# good, calibrated robot.  The simulator's wheel noise is derived from these numbers
# (OdometryDrift.wheel_noise), and they were chosen to keep its former levels (realistic:
# slip 3 mm/√m per wheel, scale 1.5 %, mismatch 0.5 %) within 1 %.
NONE = OdometryDrift("none", 0.0, 0.0, 0.0, 0.0, 0.0)
LOW = OdometryDrift("low", distance_scale_error=0.0, yaw_drift=0.0005,
                    translation_noise=0.0014, rotation_noise_per_rotation=math.radians(0.5),
                    rotation_noise_per_distance=math.radians(0.1))
MODERATE = OdometryDrift("moderate", distance_scale_error=0.015, yaw_drift=0.0147,
                         translation_noise=0.0021, rotation_noise_per_rotation=math.radians(1.0),
                         rotation_noise_per_distance=math.radians(0.2))
BAD = OdometryDrift("bad", distance_scale_error=0.05, yaw_drift=0.044,
                    translation_noise=0.007, rotation_noise_per_rotation=math.radians(3.0),
                    rotation_noise_per_distance=math.radians(0.6))
LEVELS: Dict[str, OdometryDrift] = {n.name: n for n in (NONE, LOW, MODERATE, BAD)}
# Former names (the simulator's): accepted wherever a level is, reported by the new name.
ALIASES: Dict[str, str] = {"ideal": "none", "realistic": "moderate"}


# ----------------------------------------------------- Probabilistic Robotics' model
MIN_DIRECTED_STEP = 1e-3   # m: a shorter step has no direction (δrot1 counts as 0 in the variances)


def odometry_increments(motions) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(δrot1, δtrans, δrot2), each (…,), of relative motions (…, 3) (dx, dy [m] in the
    robot's frame at the step's start, dθ [rad]): the book's turn, straight line, turn.
    Backwards (|atan2(dy, dx)| > π/2) δrot1 points the reversed heading along the motion
    and δtrans is negative.  (δtrans·cos δrot1, δtrans·sin δrot1, δrot1 + δrot2) is the
    motion again."""
    motions = se2.as_pose(motions)
    rot1 = np.arctan2(motions[..., 1], motions[..., 0])
    trans = np.hypot(motions[..., 0], motions[..., 1])
    backward = np.abs(rot1) > math.pi / 2
    rot1 = np.where(backward, se2.wrap(rot1 - math.pi), rot1)
    trans = np.where(backward, -trans, trans)
    rot2 = se2.wrap(motions[..., 2] - rot1)
    return rot1, trans, rot2


@dataclass(frozen=True)
class OdometryMotionModel:
    """Probabilistic Robotics' odometry motion model (Table 5.6) with a yaw bias and a
    distance scale error (see the module docstring).  ``alpha``: (α1, α2, α3, α4),
    dimensionless (rotation from rotation, rotation from translation, translation from
    translation, translation from rotation)."""

    name: str
    alpha: Tuple[float, float, float, float]
    yaw_bias: float = 0.0               # rad per metre driven, + = to the left
    distance_scale_error: float = 0.0   # fraction: δ̂trans = (1 + this)·δtrans before the noise

    model = "pr"

    def __post_init__(self):
        alpha = tuple(float(a) for a in self.alpha)
        if len(alpha) != 4 or not all(math.isfinite(a) and a >= 0 for a in alpha):
            raise ValueError("OdometryMotionModel.alpha must be four non-negative numbers, got {!r}".format(self.alpha))
        object.__setattr__(self, "alpha", alpha)
        if not math.isfinite(self.yaw_bias):
            raise ValueError("OdometryMotionModel.yaw_bias must be finite, got {!r}".format(self.yaw_bias))
        if not (math.isfinite(self.distance_scale_error) and self.distance_scale_error > -1):
            raise ValueError("OdometryMotionModel.distance_scale_error must be finite and exceed -1, got {!r}".format(
                self.distance_scale_error))

    @property
    def yaw_drift(self) -> float:
        """The systematic heading error per metre (the drift levels' name for it)."""
        return self.yaw_bias

    def describe(self) -> str:
        return ("odometry model '{}' (Probabilistic Robotics, sample_motion_model_odometry): alpha {} (variance of "
                "rot1 = a1 rot1^2 + a2 trans^2, trans = a3 trans^2 + a4 (rot1^2 + rot2^2), rot2 = a1 rot2^2 + a2 "
                "trans^2), yaw bias {:+.4f} rad/m ({:+.2f} deg/m), distance scale error {:+.1%}".format(
                    self.name, " ".join("{:g}".format(a) for a in self.alpha), self.yaw_bias,
                    math.degrees(self.yaw_bias), self.distance_scale_error))

    def as_dict(self) -> Dict[str, object]:
        return {"level": self.name, "model": self.model, "alpha": list(self.alpha),
                "yaw_bias_rad_per_m": self.yaw_bias, "yaw_drift_deg_per_m": math.degrees(self.yaw_bias),
                "distance_scale_error": self.distance_scale_error}

    def variances(self, motions) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The noise variances of (δrot1 [rad²], δtrans [m²], δrot2 [rad²]) for ``motions``."""
        a1, a2, a3, a4 = self.alpha
        rot1, trans, rot2 = odometry_increments(motions)
        undirected = np.abs(trans) < MIN_DIRECTED_STEP
        rot1 = np.where(undirected, 0.0, rot1)
        rot2 = np.where(undirected, se2.wrap(se2.as_pose(motions)[..., 2]), rot2)
        return (a1 * rot1 ** 2 + a2 * trans ** 2, a3 * trans ** 2 + a4 * (rot1 ** 2 + rot2 ** 2),
                a1 * rot2 ** 2 + a2 * trans ** 2)

    def sample_increments(self, motions, rng: np.random.Generator) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reported (δ̂rot1, δ̂trans, δ̂rot2) of true ``motions`` (…, 3): draws exactly
        ``motions.size`` standard normals from ``rng``, (rot1, trans, rot2) per step."""
        motions = se2.as_pose(motions)
        rot1, trans, rot2 = odometry_increments(motions)
        var_rot1, var_trans, var_rot2 = self.variances(motions)
        draws = rng.standard_normal(motions.shape)
        return (rot1 - np.sqrt(var_rot1) * draws[..., 0],
                (1.0 + self.distance_scale_error) * trans - np.sqrt(var_trans) * draws[..., 1],
                rot2 + self.yaw_bias * np.abs(trans) - np.sqrt(var_rot2) * draws[..., 2])

    def corrupt(self, motions, rng: np.random.Generator) -> np.ndarray:
        """The odometry's version of true relative motions (…, 3), as :meth:`OdometryDrift.corrupt`."""
        rot1, trans, rot2 = self.sample_increments(motions, rng)
        return np.stack([trans * np.cos(rot1), trans * np.sin(rot1), se2.wrap(rot1 + rot2)], -1)


def pr_model(alpha1: float, yaw_bias: float = 0.01, distance_scale_error: float = 0.01,
             name: Optional[str] = None) -> OdometryMotionModel:
    """The PR model with α = α1·(1, 0.2, 0.6, 0.2) (pr_moderate's proportions), yaw bias
    and scale error as pr_moderate's unless given: the robustness sweep's models."""
    alpha = tuple(round(f * alpha1, 12) for f in (1.0, 0.2, 0.6, 0.2))
    return OdometryMotionModel(name or "pr_a{:g}".format(alpha1), alpha, yaw_bias, distance_scale_error)


PR_MODERATE = pr_model(0.05, name="pr_moderate")       # α 0.05 0.01 0.03 0.01, 0.01 rad/m, +1 %
PR_BAD = OdometryMotionModel("pr_bad", (0.10, 0.02, 0.06, 0.02), yaw_bias=0.03, distance_scale_error=0.03)
PR_MODELS: Dict[str, OdometryMotionModel] = {PR_MODERATE.name: PR_MODERATE, PR_BAD.name: PR_BAD}

OdometryModel = Union[OdometryDrift, OdometryMotionModel]
MODELS: Dict[str, OdometryModel] = dict(LEVELS, **PR_MODELS)
# Which target a model is held to: "moderate" (low, moderate, pr_moderate and gentler)
# or "bad" (bad, pr_bad and anything rougher than pr_moderate).
_BAD_CLASS = {"bad", "pr_bad"}


def canonical_name(name: str) -> str:
    """A level's or model's name with the aliases resolved; ValueError for an unknown one."""
    name = ALIASES.get(name, name)
    if name not in MODELS:
        raise ValueError("unknown odometry level {!r}: one of {} (aliases: {})".format(
            name, ", ".join(MODELS), ", ".join("{} = {}".format(a, c) for a, c in ALIASES.items())))
    return name


def resolve_level(name: str) -> OdometryDrift:
    """One of :data:`LEVELS` by name or alias (``realistic`` → moderate); ValueError else."""
    name = ALIASES.get(name, name)
    if name not in LEVELS:
        raise ValueError("unknown odometry level {!r}: one of {} (aliases: {})".format(
            name, ", ".join(LEVELS), ", ".join("{} = {}".format(a, c) for a, c in ALIASES.items())))
    return LEVELS[name]


def resolve_model(name: str) -> OdometryModel:
    """A level or PR setting of :data:`MODELS` by name or alias."""
    return MODELS[canonical_name(name)]


def severity(noise: OdometryModel) -> str:
    """'moderate' or 'bad': the class whose target a model is held to (bad, pr_bad, and a
    PR model with α1 above pr_moderate's are 'bad')."""
    if noise.name in _BAD_CLASS:
        return "bad"
    if isinstance(noise, OdometryMotionModel) and noise.alpha[0] > PR_MODERATE.alpha[0] + 1e-12:
        return "bad"
    return "moderate"


def customised(base: OdometryModel, alpha: Optional[Sequence[float]] = None, yaw_bias: Optional[float] = None,
               distance_scale_error: Optional[float] = None) -> OdometryModel:
    """``base`` with some numbers replaced (None: kept): ``alpha`` (a PR model's, or makes
    one from a drift level's systematic numbers), ``yaw_bias`` [rad/m] (a drift level's
    yaw drift), ``distance_scale_error``.  Named '<model>_custom' when anything changed."""
    if alpha is None and yaw_bias is None and distance_scale_error is None:
        return base
    bias = base.yaw_drift if yaw_bias is None else float(yaw_bias)
    scale = base.distance_scale_error if distance_scale_error is None else float(distance_scale_error)
    if alpha is not None or isinstance(base, OdometryMotionModel):
        alpha = tuple(alpha) if alpha is not None else base.alpha
        return OdometryMotionModel("pr_custom", alpha, bias, scale)
    return replace(base, name="drift_custom", yaw_drift=bias, distance_scale_error=scale)


def corrupt_motions(motions, noise: OdometryModel, rng: np.random.Generator) -> np.ndarray:
    """The odometry's version of true relative motions ``motions`` (…, 3) under ``noise``
    (a level or a PR model): ``noise.corrupt(motions, rng)``."""
    return noise.corrupt(motions, rng)


def sample_motion_model_odometry(odometry_previous, odometry_current, pose, noise: OdometryModel,
                                 rng: np.random.Generator) -> np.ndarray:
    """The book's interface: a pose (…, 3) drawn after ``pose`` moved as the odometry
    reported from ``odometry_previous`` to ``odometry_current`` (each (…, 3), the
    odometry's own frame), with ``noise``."""
    motion = se2.between(odometry_previous, odometry_current)
    return se2.compose(pose, noise.corrupt(motion, rng))


def integrate_motions(start, motions) -> np.ndarray:
    """Poses (…, N + 1, 3): ``start`` (…, 3) then start ⊕ m_0 ⊕ … ⊕ m_i for motions
    (…, N, 3); leading dimensions are independent runs (e.g. one per seed)."""
    motions = se2.as_pose(motions)
    pose = np.broadcast_to(se2.as_pose(start), motions.shape[:-2] + (3,)).copy()
    poses = [pose]
    for i in range(motions.shape[-2]):
        pose = se2.compose(pose, motions[..., i, :])
        poses.append(pose)
    return np.stack(poses, -2)


def corrupt_poses(true_poses, noise: OdometryModel, rng: np.random.Generator) -> np.ndarray:
    """Odometry (N, 3) along true robot poses (N, 3): it starts at the true first pose
    and integrates the corrupted true steps between consecutive poses."""
    true_poses = se2.as_pose(true_poses).reshape(-1, 3)
    if len(true_poses) < 2:
        return true_poses.copy()
    steps = se2.between(true_poses[:-1], true_poses[1:])
    return integrate_motions(true_poses[0], corrupt_motions(steps, noise, rng))


# --------------------------------------------------------------- CARMEN logs
SYNTHETIC_TIME_STEP = 0.05   # s between messages of a synthetic clock (as carmen_to_bag's)


def scan_clock_usable(stamps, max_diff: float) -> bool:
    """Whether scan timestamps can be kept as the trajectory's clock: strictly
    increasing by more than 2·``max_diff`` s (so that association by nearest timestamp
    within ``max_diff`` pairs each scan with itself only) and never by more than a
    minute.  CSAIL's (six significant digits, 1.13486e+09) cannot."""
    steps = np.diff(np.asarray(stamps, dtype=float))
    return bool(len(steps) == 0 or (np.all(steps > 2 * max_diff) and steps.max() <= 60.0))


@dataclass
class CorruptionReport:
    """What :func:`corrupt_log` read and wrote."""

    noise: OdometryModel
    seed: int
    scans: int = 0
    odometry_messages: int = 0
    params: int = 0
    skipped: Optional[Dict[str, int]] = None
    laser_offset: float = 0.0              # m, PARAM robot_frontlaser_offset
    synthetic_time_step: Optional[float] = None   # s; None: the log's own timestamps were kept
    distance: float = 0.0                  # m driven by the robot's centre (truth)
    rotation: float = 0.0                  # rad turned (truth, absolute)
    final_position_error: float = 0.0      # m, odometry vs truth at the last scan (laser)
    final_heading_error: float = 0.0       # rad, wrapped
    lines_written: int = 0

    def as_dict(self) -> Dict[str, object]:
        return {"noise": self.noise.as_dict(), "seed": self.seed, "scans": self.scans,
                "odometry_messages": self.odometry_messages, "params": self.params, "skipped": dict(self.skipped or {}),
                "laser_offset": self.laser_offset, "synthetic_time_step": self.synthetic_time_step,
                "distance": self.distance, "rotation_deg": math.degrees(self.rotation),
                "final_position_error": self.final_position_error,
                "final_heading_error_deg": math.degrees(self.final_heading_error), "lines_written": self.lines_written}


def corrupt_log(corrected_path: str, raw_path: str, truth_path: str, noise: OdometryModel, seed: int,
                time_step: Optional[float] = None, max_diff: float = 0.01) -> CorruptionReport:
    """Turn a corrected CARMEN log into a raw one with drifting odometry, and write its
    ground truth.

    The corrected FLASER pose is the laser's; the robot's centre is it moved back by
    PARAM robot_frontlaser_offset.  The odometry C (robot centre) starts at the true
    first pose and integrates the corrupted true steps between consecutive scans
    (:func:`corrupt_poses`).  In the raw log FLASER's x y θ is C moved forward by the
    offset (the laser, as ``build_map --pose corrected`` reads it) and its odom_x odom_y
    odom_θ is C (``--pose odometry`` adds the offset: the same laser pose); an ODOM line
    after scan i keeps its logged motion relative to scan i: C_i ⊕ (T_i⁻¹ ⊕ ODOM) (before
    the first scan: unchanged); velocities as logged.  PARAMs are kept (in their place
    relative to the messages); comments and other message types are dropped.

    ``truth_path`` (TUM) gets the corrected laser pose of each scan at its timestamp.
    Timestamps: the log's own when the scans' can serve as a clock
    (:func:`scan_clock_usable`) and ``time_step`` is None; else a synthetic clock
    (``time_step``, default 0.05 s, between consecutive FLASER/ODOM messages in the log's
    order, from the first message's stamp), written into both files.  Ranges are copied
    exactly.  Raises LogFormatError for a malformed input (naming its line)."""
    from .carmen import (CarmenLog, CarmenOdom, CarmenScan, LaserGeometry, format_flaser, format_odom,
                         format_param, laser_offset_from_params, read_carmen, write_carmen)
    from .errors import LogFormatError
    from .trajectory import write_tum

    log = CarmenLog()
    # range_max inf: the ranges come back exactly as logged (no-return readings too).
    geometry = LaserGeometry(range_max=math.inf)
    items: List[Tuple[str, object]] = []
    emitted: Dict[str, str] = {}
    for record in read_carmen(corrected_path, geometry, log=log):
        for name, value in log.params.items():
            if emitted.get(name) != value:
                items.append(("param", (name, value)))
                emitted[name] = value
        items.append(("record", record))
    for name, value in log.params.items():   # PARAMs after the last message
        if emitted.get(name) != value:
            items.append(("param", (name, value)))
            emitted[name] = value
    scans = [r for kind, r in items if kind == "record" and isinstance(r, CarmenScan)]
    if len(scans) < 2:
        raise LogFormatError("{}: {} FLASER scans; a trajectory needs at least 2".format(corrected_path, len(scans)))
    report = CorruptionReport(noise, seed, scans=len(scans), params=len(emitted), skipped=dict(log.skipped))
    offset = report.laser_offset = laser_offset_from_params(log.params)
    to_robot, to_laser = np.array([-offset, 0.0, 0.0]), np.array([offset, 0.0, 0.0])

    true_laser = np.array([r.pose for r in scans], dtype=float)
    true_robot = se2.compose(true_laser, to_robot)
    odometry = corrupt_poses(true_robot, noise, np.random.default_rng(seed))
    odometry_laser = se2.compose(odometry, to_laser)
    steps = se2.between(true_robot[:-1], true_robot[1:])
    report.distance = float(np.hypot(steps[:, 0], steps[:, 1]).sum())
    report.rotation = float(np.abs(steps[:, 2]).sum())
    report.final_position_error = float(se2.distance(odometry_laser[-1], true_laser[-1]))
    report.final_heading_error = float(se2.wrap(odometry_laser[-1, 2] - true_laser[-1, 2]))

    messages = [r for kind, r in items if kind == "record"]
    scan_stamps = np.array([r.scan.stamp for r in scans], dtype=float)
    if time_step is None and not scan_clock_usable(scan_stamps, max_diff):
        time_step = SYNTHETIC_TIME_STEP
    if time_step is not None:
        if not (0 < time_step < 3600):
            raise ValueError("time_step must be a positive number of seconds below an hour, got {!r}".format(time_step))
        if not time_step > 2 * max_diff:
            raise ValueError("time_step {} s must exceed twice the association tolerance {} s".format(time_step, max_diff))
        first = messages[0].scan.stamp if isinstance(messages[0], CarmenScan) else messages[0].stamp
        start = first if first > 0 else 1.0
        # As the log prints them (1 µs), so that the log and the TUM file hold the same numbers.
        message_stamps = np.array([float("{:.6f}".format(start + i * time_step)) for i in range(len(messages))])
        report.synthetic_time_step = time_step
    else:
        message_stamps = np.array([float("{:.6f}".format(m.scan.stamp if isinstance(m, CarmenScan) else m.stamp))
                                   for m in messages])
    is_scan = np.array([isinstance(m, CarmenScan) for m in messages])

    header = ["# raw log written by corrupt_odometry from {}".format(corrected_path),
              "# FLASER x y theta, odom_x odom_y odom_theta and ODOM poses are drifting odometry: " + noise.describe()
              + ", seed {}".format(seed),
              "# ground truth (corrected laser poses, TUM): {}".format(truth_path)]
    if time_step is not None:
        header.append("# timestamps: synthetic, one message every {} s in the corrected log's order".format(time_step))

    def lines():
        yield from header
        scan_index = message_index = -1
        for kind, item in items:
            if kind == "param":
                yield format_param(item[0], item[1])
                continue
            message_index += 1
            stamp = message_stamps[message_index]
            if isinstance(item, CarmenScan):
                scan_index += 1
                yield format_flaser(item.scan.ranges, odometry_laser[scan_index], odometry[scan_index], stamp)
            elif isinstance(item, CarmenOdom):
                report.odometry_messages += 1
                i = max(scan_index, 0)
                logged = se2.between(true_robot[i], np.asarray(item.pose, dtype=float))
                yield format_odom(se2.compose(odometry[i], logged), item.linear, item.angular, stamp)

    report.lines_written = write_carmen(raw_path, lines())
    write_tum(truth_path, message_stamps[is_scan], true_laser,
              ["ground truth of {}: the corrected laser pose of each scan of {}".format(raw_path, corrected_path)]
              + (["synthetic timestamps, as in the raw log (one message every {} s)".format(time_step)]
                 if time_step is not None else []))
    return report
