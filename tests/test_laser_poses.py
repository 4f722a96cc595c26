"""The one home of the laser pose per ray: from transforms and from odometry."""
import math
import time

import numpy as np

from ndt2d_mapping import laser_poses, se2
from ndt2d_mapping.poses import PoseHistory
from ndt2d_mapping.scan import ScanData


def sweep(beams=90, time_increment=0.1 / 90):
    return ScanData(stamp=5.0, ranges=np.ones(beams), angle_min=-math.pi, angle_max=math.pi * (1 - 2 / beams),
                    angle_increment=2 * math.pi / beams, time_increment=time_increment, frame_id="laser")


def test_from_lookups_interpolates_between_the_first_middle_and_last_ray():
    asked = []

    def lookup(fixed, frame, t):      # the laser turns at 1 rad/s and drives at 2 m/s along x
        asked.append((fixed, frame, t))
        return 2.0 * (t - 5.0), 0.0, 1.0 * (t - 5.0), 0.01

    scan = sweep()
    poses, tilt = laser_poses.from_lookups(scan, lookup, "odom")
    last = scan.stamp + scan.time_increment * (len(scan.ranges) - 1)
    assert [a[2] for a in asked] == [scan.stamp, (scan.stamp + last) / 2, last] and tilt == 0.01
    times = scan.stamp + scan.time_increment * np.arange(len(scan.ranges))
    np.testing.assert_allclose(poses[:, 0], 2.0 * (times - 5.0), atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], times - 5.0, atol=1e-12)
    still, _ = laser_poses.from_lookups(sweep(time_increment=0.0), lookup, "odom")
    assert still.shape == (3,)


def test_from_odometry_applies_the_mounting():
    history = PoseHistory()
    for t in np.arange(4.9, 5.3, 0.02):
        history.append(t, (t - 5.0, 0.5, math.pi / 2))
    mounting = (0.2, 0.0, 0.1)
    poses = laser_poses.from_odometry(sweep(), history, mounting)
    base = laser_poses.ray_poses(sweep(), history)
    np.testing.assert_allclose(poses, se2.compose(base, np.array(mounting)), atol=1e-12)
    # Facing +y, the laser 0.2 m ahead of the base is 0.2 m further in y.
    np.testing.assert_allclose(poses[0, :2] - base[0, :2], (0.0, 0.2), atol=1e-12)
    np.testing.assert_array_equal(laser_poses.mounted(base, (0.0, 0.0, 0.0)), base)


# ---------------------------------------------------------------- de-skewing with smoothed motion
def true_motion(t):
    """A robot speeding up along x and into a turn: 0.5 m/s + 1 m/s², 0.2 rad/s + 3 rad/s²
    (the drive's limits), from t = 5 s."""
    s = t - 5.0
    yaw = 0.2 * s + 1.5 * s * s
    return np.column_stack([0.5 * s + 0.5 * s * s, 0.05 * s * s, yaw])


def sweep_motion(poses):
    """The motion over the sweep: last ray's pose in the first ray's frame."""
    return se2.between(poses[0], poses[-1])


def odometry(times, noise, rng):
    """Odometry of true_motion at ``times`` with a random walk of ``noise`` (per sample)
    on x, y and heading."""
    return true_motion(times) + np.cumsum(rng.normal(0.0, noise, (len(times), 3)), axis=0) * [1.0, 1.0, 1.0]


def test_smoothing_keeps_a_smooth_accelerating_motion():
    """No noise: the linear fits around the three sample times lose nothing that matters
    (a constant acceleration shifts each fit by the same amount, which cancels in the
    motion from the first ray)."""
    times = np.arange(4.0, 6.0, 0.02)
    history = PoseHistory(max_age=1e9)
    for t, pose in zip(times, true_motion(times)):
        history.append(t, tuple(pose))
    scan = sweep(beams=720, time_increment=0.1 / 720)
    raw = laser_poses.from_odometry(scan, history, (0.0, 0.0, 0.0))
    smooth = laser_poses.from_odometry(scan, history, (0.0, 0.0, 0.0), window=0.3)
    np.testing.assert_allclose(smooth[0], raw[0], atol=1e-12)        # the first ray keeps the odometry's pose
    exact = sweep_motion(true_motion(np.array([scan.stamp, scan.stamp + 0.1 * 719 / 720])))
    assert np.abs(sweep_motion(smooth) - exact).max() < 2e-4
    assert np.abs(sweep_motion(raw) - exact).max() < 2e-4


def test_smoothing_halves_the_sweeps_error_from_noisy_odometry():
    rng = np.random.default_rng(3)
    errors = {0.0: [], 0.3: []}
    scan = sweep(beams=360, time_increment=0.1 / 360)
    for _ in range(60):
        times = np.arange(4.5, 5.6, 0.02)          # odometry at 50 Hz with heading noise of 0.03 deg a sample
        history = PoseHistory(max_age=1e9)
        for t, pose in zip(times, odometry(times, np.radians(0.03), rng)):
            history.append(t, tuple(pose))
        exact = sweep_motion(true_motion(np.array([scan.stamp, scan.stamp + 0.1 * 359 / 360])))
        for window in errors:
            poses = laser_poses.from_odometry(scan, history, (0.0, 0.0, 0.0), window=window)
            errors[window].append(math.remainder(sweep_motion(poses)[2] - exact[2], 2 * math.pi))
    rms = {w: math.sqrt(np.mean(np.square(e))) for w, e in errors.items()}
    assert rms[0.3] < 0.6 * rms[0.0], rms


def test_smoothed_lookups_and_odometry_agree_and_missing_samples_are_left_out():
    times = np.arange(4.0, 5.2, 0.01)
    rng = np.random.default_rng(4)
    poses = odometry(times, 0.0005, rng)
    history = PoseHistory(max_age=1e9)
    for t, pose in zip(times, poses):
        history.append(t, tuple(pose))
    scan = sweep()
    asked = []

    def lookup(fixed, frame, t):
        asked.append(t)
        return (*history.interpolate([t])[0], 0.0)

    a, _ = laser_poses.from_lookups(scan, lookup, "odom", window=0.3)
    b = laser_poses.from_odometry(scan, history, (0.0, 0.0, 0.0), window=0.3)
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert min(asked) < scan.stamp - 0.05 and max(asked) > scan.stamp + 0.15   # the window's samples
    # The end of the data: what is not there yet is left out (the fit then uses the rest) ...
    late = sweep()
    late.stamp = 5.05                                                        # sweep 5.05 .. 5.15, data to 5.19

    def short_lookup(fixed, frame, t):
        if t > times[-1]:
            raise laser_poses.PoseOutOfRange("not yet")
        return lookup(fixed, frame, t)

    got, _ = laser_poses.from_lookups(late, short_lookup, "odom", window=0.3)
    assert np.isfinite(got).all() and len(got) == len(late.ranges)
    # ... but the sweep itself must be there.
    late.stamp = 5.15
    try:
        laser_poses.from_lookups(late, short_lookup, "odom", window=0.3)
        raise AssertionError("a sweep beyond the data was given poses")
    except laser_poses.PoseOutOfRange:
        pass


def test_deskew_window_is_checked():
    import pytest
    from ndt2d_mapping.errors import ConfigError
    from ndt2d_mapping.presets import load_preset

    assert load_preset("default").frontend.deskew_window == 0.0
    assert load_preset("default", {"deskew_window": 0.3}).frontend.deskew_window == 0.3
    for bad in (-0.1, 3.0, float("nan"), True, "three"):
        with pytest.raises(ConfigError, match="deskew_window"):
            load_preset("default", {"deskew_window": bad})


def test_smoothing_at_the_end_of_a_bag_uses_no_held_samples():
    """A bag's odometry may end just after a sweep (bag_io allows 0.05 s): the window's
    samples past the end are left out, not held at the last pose."""
    times = np.arange(4.0, 5.17, 0.02)                    # the last sample 0.06 s after the last ray
    history = PoseHistory(max_age=1e9)
    for t in times:
        history.append(t, (0.5 * (t - 4.0), 0.0, 0.0))
    scan = sweep()
    poses = laser_poses.from_odometry(scan, history, (0.0, 0.0, 0.0), tolerance=0.05, window=0.3)
    beam = scan.stamp + scan.time_increment * np.arange(len(scan.ranges))
    np.testing.assert_allclose(poses[:, 0], 0.5 * (beam - 4.0), atol=1e-9)


def test_a_window_too_short_for_a_fit_is_refused():
    import pytest
    from ndt2d_mapping.errors import ConfigError
    from ndt2d_mapping.presets import load_preset

    with pytest.raises(ConfigError, match="0.2 to 2 s"):
        load_preset("default", {"deskew_window": 0.1})


# ---------------------------------------------------------------------- live odometry
def live_tracker(wait=1.0):
    from ndt2d_mapping.poses import OdometryTracker

    tracker = OdometryTracker(max_jump=0.5, wait=wait)
    for t in np.arange(4.9, 5.05, 0.02):          # standing still up to 5.04 s
        tracker.add(float(t), (0.0, 0.0, 0.0), (0.0, 0.0))
    return tracker


def test_a_recorded_history_is_complete_and_never_waits():
    history = PoseHistory()
    assert not history.wait_until(1.0)
    history.append(2.0, (0.0, 0.0, 0.0))
    assert history.wait_until(2.0) and history.wait_until(1.0) and not history.wait_until(2.01)


def test_gating_and_the_latest_odometry_wait_for_the_scans_own_odometry():
    """The scan's last ray is at 5.099 s, the odometry received so far ends at 5.04 s:
    its own odometry, which shows the robot starting to turn, comes 0.1 s after it (on
    another connection, as from rosbag play): the gate and the latest odometry see it,
    as build_map does from the bag."""
    import threading

    tracker = live_tracker()
    source = laser_poses.LookupSource(lambda *a: (0.0, 0.0, 0.0, 0.0), "odom", "base_footprint", tracker)
    source._mountings["laser"] = (0.0, 0.0, 0.0)

    def later():
        time.sleep(0.1)
        tracker.add(5.06, (0.0, 0.0, 0.01), (0.0, 0.5))
        tracker.add(5.10, (0.0, 0.0, 0.03), (0.0, 0.5))

    scan = sweep()
    threading.Thread(target=later).start()
    assert source.motion(scan.stamp, laser_poses.last_ray_time(scan)) == (0.0, 0.5)
    pose, _ = source.laser_poses(scan, True, 0.0)
    np.testing.assert_allclose(pose, (0.0, 0.0, 0.01))      # the newest at or before the last ray


def test_quiet_odometry_is_waited_for_once():
    tracker = live_tracker(wait=0.2)
    started = time.monotonic()
    assert not tracker.wait_until(6.0)
    assert time.monotonic() - started >= 0.19
    started = time.monotonic()
    assert not tracker.wait_until(6.1) and time.monotonic() - started < 0.05      # quiet: no second wait
    tracker.add(5.5, (0.0, 0.0, 0.0), (0.0, 0.0))                                   # it speaks again
    started = time.monotonic()
    assert not tracker.wait_until(6.2) and time.monotonic() - started >= 0.19
