"""Pose from 2D–3D correspondences: ``solve_pnp`` (DESIGN §5) and its result type.

Methods (``method=``):

- ``"score_ransac"`` (alias ``"ransac"``): score-guided RANSAC. PROSAC-style progressive sampling
  over the correspondences ranked by score (uniform sampling when ``scores`` is None), a batched
  Lambda Twist P3P minimal solver in NumPy (every real solution is a hypothesis; the scoring below is
  the disambiguation), MSAC scoring of all hypotheses of a batch over all correspondences at once,
  local optimisation of each new best model, a PROSAC-style confidence bound for termination, and a
  final Levenberg–Marquardt refinement on SE(3) over the inliers. Deterministic for a seed.
- ``"weighted"``: EPro-PnP-style confidence-weighted LM with an adaptive Huber cost, from
  ``initial_pose=`` (4x4 ``T_camera_from_cloud``) or from score_ransac.
- ``"opencv"``: the peers' baseline exactly (PROTOCOL.md §4): ``cv2.solvePnPRansac``, SOLVEPNP_P3P,
  50,000 iterations, 8 px, confidence 0.99, no initial guess; OpenCV re-estimates the final pose on
  its inliers with EPnP.
- ``"poselib"``: PoseLib's ``estimate_absolute_pose`` (PROSAC when scores are given) when the optional
  ``poselib`` package is installed.

Bad values never raise (too few correspondences, NaN/inf, invalid intrinsics, degenerate sets, no
pose in front of the camera): the result has ``success=False`` and a ``reason``. Wrong shapes, dtypes
or options from a caller raise ``ValueError`` (``grip.errors.GripInputError`` for the arrays).

``pose_hypotheses`` (grip.pnp.hypotheses) returns up to k distinct poses (sequential RANSAC: the ordinary
solve first, then solves on the correspondences no earlier pose explains); ``pose_inliers`` applies the
inlier rule below to any pose.

For every method, ``inliers`` are the correspondences whose reprojection error under the returned pose
is below ``reprojection_error`` and that lie in front of the camera (depth > 0), and ``success``
requires at least ``min_inliers`` (6) of them and a rigid pose (rotation block orthonormal with det +1 to
1e-6; the P3P solver already drops non-rotation solutions, which coincident pixels can produce).
"""

from grip.pnp.backends import poselib_available
from grip.pnp.hypotheses import pose_distance, pose_hypotheses
from grip.pnp.solve import (
    DEFAULT_MAX_ITERATIONS,
    METHODS,
    MIN_CORRESPONDENCES,
    PnPResult,
    pose_inliers,
    solve_pnp,
)

__all__ = [
    "DEFAULT_MAX_ITERATIONS",
    "METHODS",
    "MIN_CORRESPONDENCES",
    "PnPResult",
    "pose_distance",
    "pose_hypotheses",
    "pose_inliers",
    "poselib_available",
    "solve_pnp",
]
