"""Synthetic indoor RGB-D sequences in the 7-Scenes layout (``grip data synth``; see docs/synth.md).

``generate(out_dir, scenes=..., sequences=..., frames=..., size=(W, H), seed=...)`` renders rooms with
furniture and tabletop objects, textured with scikit-image's bundled photographs and procedural textures,
along handheld-like trajectories, with a Kinect-like depth model. CPU only (NumPy + OpenCV).
"""

from grip.data.synth.generate import (
    DEFAULT_SIZE,
    GENERATOR_VERSION,
    build_scene,
    camera_matrix,
    generate,
    scene_role,
    sequence_poses,
    split_sequences,
)

__all__ = [
    "DEFAULT_SIZE",
    "GENERATOR_VERSION",
    "build_scene",
    "camera_matrix",
    "generate",
    "scene_role",
    "sequence_poses",
    "split_sequences",
]
