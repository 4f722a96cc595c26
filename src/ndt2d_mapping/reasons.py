"""Why a scan (or another input) was not used: one enum, and the counters that every
component keeps with it.  Diagnostics, map files, ``build_map``'s summary and the
benchmark all read these counters, so a reason is named and counted once."""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Dict, Mapping


class Reason(str, enum.Enum):
    """A reason an input was skipped; the value is the name it is counted under."""

    # the message itself (ndt2d_mapping.validation, scan.validate_scan)
    BAD_HEADER = "bad_header"            # a LaserScan field that is not finite or out of bounds
    BAD_TIME = "bad_time"                # a stamp outside ROS time, or a sweep longer than a second
    TOO_MANY_BEAMS = "too_many_beams"
    BAD_FRAME_ID = "bad_frame_id"        # empty, too long or not printable
    BAD_POSE = "bad_pose"                # a pose, twist or quaternion not finite / not a rotation / beyond max_extent
    LENGTH_MISMATCH = "length_mismatch"  # ranges disagree with angle_min / angle_max / angle_increment
    ZERO_INCREMENT = "zero_increment"
    NO_VALID_RANGES = "no_valid_ranges"  # no range finite and within [range_min, min(range_max, max_range)]
    TOO_MANY_POSES = "too_many_poses"    # a bag with more transforms / odometry than are kept
    # the front end
    NO_POSE = "no_pose"                  # no laser pose for the scan's times (tf, odometry)
    TILTED = "tilted"                    # the laser plane leans more than max_tilt
    ROTATING = "rotating"                # gating no_rotation / stationary_only
    MOVING = "moving"                    # gating stationary_only
    # the back ends
    MAP_FULL = "map_full"                # the map holds what a map file can: further scans are not added
    NOT_LOCALIZED = "not_localized"      # localization: the match failed, the prediction was kept
    ERROR = "error"                      # an unexpected error while mapping the scan (logged)
    # the node
    QUEUE_FULL = "queue_full"            # the mapper was behind: the oldest queued scan was dropped
    PAUSED = "paused"                    # new measurements paused (~pause)


@dataclass
class ScanCounters:
    """What became of the scans one component saw."""

    received: int = 0
    used: int = 0
    skipped: Dict[str, int] = field(default_factory=dict)
    points_used: int = 0
    points_refused: int = 0
    processing_time: float = 0.0        # s spent on the scans used
    last_processing_time: float = 0.0

    def skip(self, reason) -> str:
        """Count one scan skipped for ``reason`` (a :class:`Reason` or its value)."""
        key = Reason(reason).value
        self.skipped[key] = self.skipped.get(key, 0) + 1
        return key

    def use(self, points: int, seconds: float) -> None:
        self.used += 1
        self.points_used += points
        self.processing_time += seconds
        self.last_processing_time = seconds

    def as_dict(self) -> Dict[str, object]:
        return {"received": self.received, "used": self.used, "skipped": dict(self.skipped),
                "points_used": self.points_used, "points_refused": self.points_refused,
                "processing_time": self.processing_time}


def merged(*counts: Mapping[str, int]) -> Dict[str, int]:
    """Skip counts of several components added up, by reason."""
    out: Dict[str, int] = {}
    for part in counts:
        for key, value in part.items():
            out[key] = out.get(key, 0) + value
    return dict(sorted(out.items()))
