"""What inference needs to know about a model besides its graphs: input size, strides, the point pyramid,
matching, pose estimation and the acceptance rule (torch-free).

An :class:`InferenceSpec` is written into a bundle's ``manifest.json`` by ``export.bundle`` and read back
by the engine (:func:`spec_from_json`); the torch path builds the same object from a model config
(``model.inference.inference_spec``), so both run one preprocessing, one matching and one PnP.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from grip.errors import GripInputError
from grip.runtime.matching import MatchingConfig
from grip.runtime.pyramid import PyramidConfig


@dataclass(frozen=True)
class PoseSettings:
    """PnP of every stage (``pnp`` of the model config)."""

    method: str = "score_ransac"
    max_iterations: int = 500
    reprojection_error: float = 8.0  # original-image pixels, or pixels at reference_width (scaled)
    reference_width: float | None = None
    coarse_prior: bool = False  # solve a coarse pose on the matched (patch centre, node) pairs first
    t0_hypothesis: bool = True  # stage 2: score T0 as the first RANSAC hypothesis
    # stage 2: keep T0 (with its inliers) unless the refined pose has more inlier support on stage 2's
    # correspondences (grip.runtime.pipeline.keep_initial_pose). A manifest without the key reads True; the
    # key is written only when False (spec_to_json), so the manifests of models with the default are unchanged
    keep_t0: bool = True


@dataclass(frozen=True)
class Acceptance:
    """When a pose counts as found (docs/engine.md): at least ``min_inliers`` PnP inliers and an inlier
    share (inliers / correspondences) of at least ``min_inlier_ratio``. Provisional defaults until they are
    calibrated on validation data."""

    min_inliers: int = 30
    min_inlier_ratio: float = 0.2

    def __post_init__(self) -> None:
        if self.min_inliers < 0 or not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise GripInputError(
                "acceptance", "needs min_inliers >= 0 and 0 <= min_inlier_ratio <= 1", field="values"
            )


@dataclass(frozen=True)
class InferenceSpec:
    """Everything outside the graphs that the pipeline needs (see the module doc)."""

    input_height: int
    input_width: int
    coarse_stride: int
    fine_stride: int
    pyramid: PyramidConfig
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    pose: PoseSettings = field(default_factory=PoseSettings)
    acceptance: Acceptance = field(default_factory=Acceptance)
    test_points: int | None = None  # seeded random subset of the cloud before the pyramid (None: all)

    @property
    def coarse_hw(self) -> tuple[int, int]:
        return self.input_height // self.coarse_stride, self.input_width // self.coarse_stride

    @property
    def fine_hw(self) -> tuple[int, int]:
        return self.input_height // self.fine_stride, self.input_width // self.fine_stride

    @property
    def input_hw(self) -> tuple[int, int]:
        return self.input_height, self.input_width


def spec_to_json(spec: InferenceSpec) -> dict[str, Any]:
    """JSON-friendly dict (tuples become lists; ``pose.keep_t0`` only when it is False, the matching's
    ``prior_radius_*``, ``guided``, ``guided_starts`` and ``guided_screen`` only when set: a model with the
    defaults writes the manifest it wrote before them)."""
    out = dataclasses.asdict(spec)
    out["pyramid"]["neighbor_limits"] = list(spec.pyramid.neighbor_limits)
    out["matching"]["guided"] = [list(radii) for radii in spec.matching.guided]
    for key in ("prior_radius_c", "prior_radius_f", "guided"):
        if out["matching"][key] in (None, []):
            del out["matching"][key]
    if spec.matching.guided_starts == 1:
        del out["matching"]["guided_starts"]
    if spec.matching.guided_screen == 0:
        del out["matching"]["guided_screen"]
    if spec.pose.keep_t0:  # the default, also what a manifest without the key means (PoseSettings)
        del out["pose"]["keep_t0"]
    return out


def _section(cls: type, data: Any, source: str, name: str) -> Any:
    if not isinstance(data, dict):
        raise GripInputError(source, f"{name} must be an object", field=name)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise GripInputError(source, f"unknown keys in {name}: {unknown}", field=name)
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    try:
        return cls(**values)
    except TypeError as exc:
        raise GripInputError(source, f"bad {name}: {exc}", field=name) from None


def spec_from_json(data: Any, source: str = "manifest.json") -> InferenceSpec:
    """The inverse of :func:`spec_to_json`; a GripInputError naming ``source`` and the section when a field
    is missing, unknown or of the wrong kind."""
    if not isinstance(data, dict):
        raise GripInputError(source, "inference spec must be an object", field="inference")
    sections = {"pyramid": PyramidConfig, "matching": MatchingConfig, "pose": PoseSettings,
                "acceptance": Acceptance}  # fmt: skip
    kwargs: dict[str, Any] = {}
    for name, cls in sections.items():
        if name not in data:
            raise GripInputError(source, f"inference spec lacks {name!r}", field=name)
        kwargs[name] = _section(cls, data[name], source, name)
    for name in ("input_height", "input_width", "coarse_stride", "fine_stride"):
        value = data.get(name)
        if not isinstance(value, int) or value <= 0:
            raise GripInputError(source, f"{name} must be a positive integer, got {value!r}", field=name)
        kwargs[name] = value
    test_points = data.get("test_points")
    if test_points is not None and (not isinstance(test_points, int) or test_points <= 0):
        raise GripInputError(
            source, f"test_points must be null or > 0, got {test_points!r}", field="test_points"
        )
    unknown = sorted(set(data) - set(kwargs) - {"test_points"})
    if unknown:
        raise GripInputError(source, f"unknown keys in the inference spec: {unknown}", field="inference")
    spec = InferenceSpec(test_points=test_points, **kwargs)
    if len(spec.pyramid.neighbor_limits) != spec.pyramid.num_stages:
        raise GripInputError(source, "pyramid.neighbor_limits needs one entry per stage", field="pyramid")
    return spec
