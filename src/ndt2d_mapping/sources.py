"""The inputs of the offline commands: a CARMEN log or a rosbag, told apart by content.
The rosbag reader is ROS-side code (rosbag, message types: ``nodes/bag_io``); the
mapping core (``offline``) only takes the (scan, pose source) records either yields."""
from __future__ import annotations

import zlib
from typing import Iterator, Optional, Tuple

import numpy as np

from .carmen import CarmenLog, carmen_scans
from .errors import LogFormatError, UntrustedFileError
from .validation import read_bounded_lines


def open_records(path: str, **options) -> Tuple[Iterator[Tuple[object, np.ndarray]], object]:
    """Records of a CARMEN log or a rosbag (by content), and the object that collects
    what reading found (skipped types, the stopping error)."""
    try:
        with open(path, "rb") as probe:
            head = probe.read(13)
    except OSError as exc:
        raise LogFormatError("{}: cannot open: {}".format(path, exc.strerror or exc)) from None
    if head.startswith(b"#ROSBAG V2.0"):
        from .nodes.bag_io import BagLog, bag_records  # rosbag needs the ROS Python packages

        log = BagLog()
        bag_options = {k: options[k] for k in ("topic", "odom_topic", "fixed_frame", "keep_partial") if k in options}
        return bag_records(path, log=log, **bag_options), log
    log = CarmenLog()
    carmen_options = {k: options[k] for k in ("pose", "laser_offset", "geometry", "keep_partial") if k in options}
    return carmen_scans(path, log=log, **carmen_options), log


def count_scans(path: str) -> Optional[int]:
    """Number of FLASER lines of a CARMEN log (for a progress bar), None for bags."""
    try:
        from .carmen import open_log

        with open(path, "rb") as probe:
            if probe.read(13).startswith(b"#ROSBAG V2.0"):
                return None
        with open_log(path) as stream:
            return sum(1 for line in read_bounded_lines(stream) if line.startswith("FLASER"))
    except (OSError, EOFError, zlib.error, LogFormatError, UntrustedFileError):   # reading proper will report it
        return None
