"""The real sample pair the checkout ships (tests/fixtures/real/sun3d-studyroom): the demo's and the load
test's real payload."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from grip import geometry, io

SUN3D = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "real" / "sun3d-studyroom"


def sun3d_pair(
    frames: tuple[int, int, int] = (935, 936, 937),
) -> tuple[Path, np.ndarray, np.ndarray, np.ndarray]:
    """(image path, cloud (N, 3) world frame, K, T_camera_from_cloud): the middle frame's image against the
    depth of the other two fused in the SUN3D world frame (every 2nd pixel)."""
    K = io.parse_intrinsics(str(SUN3D / "camera-intrinsics.txt"))
    seq = SUN3D / "seq-01"
    parts = []
    for f in (frames[0], frames[2]):
        depth = io.read_depth(seq / f"frame-{f:06d}.depth.png")[::2, ::2]
        pts, _ = geometry.backproject_depth(depth, geometry.scale_intrinsics(K, 2))
        world_from_camera = io.read_matrix(seq / f"frame-{f:06d}.pose.txt", (4, 4))
        parts.append(geometry.transform_points(world_from_camera, pts))
    cloud = np.concatenate(parts).astype(np.float32)
    world_from_camera = io.read_matrix(seq / f"frame-{frames[1]:06d}.pose.txt", (4, 4))
    return seq / f"frame-{frames[1]:06d}.color.png", cloud, K, geometry.invert_pose(world_from_camera)
