"""The NDT map and its maths, split by job:

* :mod:`.cells` - the configuration, 2×2 maths, the cell models (the thesis's reference
  :class:`GridCell`) and :class:`CellArrays`;
* :mod:`.grid` - :class:`NDTGrid`, the vectorised sparse grid the mapper fills;
* :mod:`.score` - lookups of cells around points, and the NDT score with its gradient
  and Hessian for scan matching (:class:`NDTTarget`).
"""
from .cells import (CELL_UPDATES, LINE_FITS, MAX_CELL_INDEX, CellArrays, GridCell, NDTConfig, ReferenceGrid,
                    covariance_from_axes, least_squares_angle, stddevs_along, sym2_eig)
from .grid import NDTGrid
from .score import CellLookup, Evaluation, NDTTarget, score_constants

__all__ = ["CELL_UPDATES", "LINE_FITS", "MAX_CELL_INDEX", "CellArrays", "GridCell", "NDTConfig", "ReferenceGrid",
           "covariance_from_axes", "least_squares_angle", "stddevs_along", "sym2_eig", "NDTGrid", "CellLookup",
           "Evaluation", "NDTTarget", "score_constants"]
