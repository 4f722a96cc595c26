"""The back ends behind the one front end: what a used scan does to the map.

* :class:`~.known_poses.KnownPosesBackend` - the poses given are trusted (the thesis);
* :class:`~.slam.SlamBackend` - odometry corrected by scan matching, keyframes in a pose
  graph with loop closure, the map rebuilt at the corrected poses;
* :class:`~.localization.LocalizationBackend` - scans matched against a saved map, which
  is left as it is.

All share :class:`~.base.Backend`'s interface; :func:`make_backend` is the one place
that chooses one (GTSAM is imported only when SLAM is chosen).
"""
from __future__ import annotations


from ..errors import MapFileError
from ..nodes.config import LOCALIZATION, MAPPING
from .base import Backend, MapChanges


def make_backend(settings, mode: str = MAPPING, loaded=None) -> Backend:
    """The back end for ``settings.backend`` and the node's ``mode``; ``loaded``: a
    :class:`~ndt2d_mapping.mapfile.LoadedMap` to continue (or to localize in)."""
    if mode == LOCALIZATION:
        from .localization import LocalizationBackend

        if loaded is None:
            raise MapFileError("localization needs a map to localize in (~map_file)")
        return LocalizationBackend(settings, loaded)
    if settings.slam:
        from .slam import SlamBackend

        return SlamBackend(settings, loaded)
    from .known_poses import KnownPosesBackend

    return KnownPosesBackend(settings, loaded)


__all__ = ["Backend", "MapChanges", "make_backend"]
