"""Request fields and response bodies of the HTTP API (DESIGN §5), as pydantic models: the form fields'
JSON is validated with them and OpenAPI (/docs) shows them with examples."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from grip.errors import GripInputError
from grip.geometry import up_candidates

Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Matrix4 = Annotated[list[Annotated[list[Number], Field(min_length=4, max_length=4)]],
                    Field(min_length=4, max_length=4)]  # fmt: skip


class Intrinsics(BaseModel):
    """The ``intrinsics`` form field: pinhole intrinsics of the image as uploaded (pixels)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"example": {"fx": 570.3, "fy": 570.3,
                              "cx": 320.0, "cy": 240.0}})  # fmt: skip
    fx: Number = Field(ge=1e-3, le=1e6, description="focal length in pixels (positive)")
    fy: Number = Field(ge=1e-3, le=1e6, description="focal length in pixels (positive)")
    cx: Number
    cy: Number


class Options(BaseModel):
    """The optional ``options`` form field."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"example": {"solver": "ransac", "seed": 0,
                              "return_correspondences": True, "max_correspondences": 500,
                              "hypotheses": 1}})  # fmt: skip
    solver: Literal["ransac", "weighted"] | None = Field(None, description="final PnP (default: the model's)")
    seed: int = Field(0, ge=0, le=2**32 - 1, strict=True, description="PnP seed: same seed, same answer")
    return_correspondences: bool = Field(True, strict=True)
    max_correspondences: int | None = Field(
        None, ge=0, strict=True, description="at most this many, best first"
    )
    hypotheses: int = Field(1, ge=1, le=8, strict=True, description="stage 2 at up to this many distinct "
                            "stage-1 poses (RANSAC modes), the one with the most inliers reported; each "
                            "extra one costs about one stage-2 run")  # fmt: skip
    cloud_up: str | list[float] | None = Field(
        None,
        description="the up direction of the cloud's frame when it is not +z: an axis (x, -y, +z, ...) "
        'or three numbers; the models were trained on z-up clouds (default: the cloud as given); "auto" '
        "tries the six axes and keeps the best supported (six times the cost; the response's cloud_up "
        "says which)",
        examples=["-y", [0.0, 1.0, 0.0], "auto"],
    )

    @field_validator("cloud_up")
    @classmethod
    def _valid_up(cls, value: str | list[float] | None) -> str | list[float] | None:
        if value is not None:
            try:
                up_candidates(value)
            except GripInputError as exc:
                raise ValueError(str(exc)) from None
        return value


class InitialPose(BaseModel):
    """The optional ``initial_pose`` form field: a JSON 4x4 list (``T_camera_from_cloud``)."""

    T: Matrix4


# ----------------------------------------------------------------------------- responses (documentation)
class Pose(BaseModel):
    T_camera_from_cloud: list[list[float]]
    rotation: list[list[float]]
    translation: list[float]
    quaternion_wxyz: list[float]


class CorrespondencesOut(BaseModel):
    pixels: list[list[float]] = Field(description="(u, v) image pixels, best first")
    points: list[list[float]] = Field(description="(x, y, z) cloud points")
    scores: list[float]
    inlier: list[bool]


class Stage1Out(BaseModel):
    pose: Pose | None
    num_correspondences: int
    num_inliers: int


class Stage2Out(BaseModel):
    initial_pose: Pose | None = Field(description="the T0 stage 2 refined (stage 1's pose or initial_pose)")
    initial_pose_inliers: int | None = Field(description="T0's PnP inliers on stage 2's correspondences")
    kept_initial_pose: bool = Field(description="T0 kept: the refined pose had no more inliers")
    hypotheses: int = Field(description="T0 hypotheses refined (options.hypotheses, fewer if fewer modes)")
    chosen_hypothesis: int = Field(description="0-based index of the reported one (0: stage 1's best pose)")


class ModelInfo(BaseModel):
    model_config = ConfigDict(extra="allow", protected_namespaces=())
    name: str
    version: Any = None
    sha256: str | None = None
    stage: int | None = None


_POSE_EXAMPLE = {
    "T_camera_from_cloud": [[1, 0, 0, 0.1], [0, 1, 0, 0.0], [0, 0, 1, 0.2], [0, 0, 0, 1]],
    "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
    "translation": [0.1, 0.0, 0.2],
    "quaternion_wxyz": [1, 0, 0, 0],
}
REGISTER_EXAMPLE = {
    "success": True,
    "pose": _POSE_EXAMPLE,
    "num_correspondences": 2,
    "num_inliers": 2,
    "inlier_ratio": 1.0,
    "correspondences": {
        "pixels": [[100.5, 80.0], [200.0, 150.5]],
        "points": [[0.1, 0.2, 2.0], [0.5, 0.4, 2.1]],
        "scores": [0.93, 0.88],
        "inlier": [True, True],
    },  # fmt: skip
    "stage1": {"pose": _POSE_EXAMPLE, "num_correspondences": 2, "num_inliers": 2},
    "stage2": {
        "initial_pose": _POSE_EXAMPLE,
        "initial_pose_inliers": 2,
        "kept_initial_pose": False,
        "hypotheses": 1,
        "chosen_hypothesis": 0,
    },  # fmt: skip
    "timings_ms": {
        "decode": 6.1,
        "preprocess": 127.7,
        "stage1": 224.6,
        "splat": 21.0,
        "stage2": 117.5,
        "pose": 6.4,
        "total": 564.4,
    },  # fmt: skip
    "model": {"name": "stage2-cpu-small", "version": 1, "sha256": "3f2a...", "stage": 2},
}


class RegisterResponse(BaseModel):
    """200 of ``POST /register``; ``success`` false comes with a ``reason`` and ``pose`` null."""

    model_config = ConfigDict(json_schema_extra={"example": REGISTER_EXAMPLE})
    success: bool
    reason: str | None = Field(None, description="why no pose was accepted (only when success is false)")
    pose: Pose | None
    num_correspondences: int
    num_inliers: int
    inlier_ratio: float
    correspondences: CorrespondencesOut | None = Field(
        None, description="absent with return_correspondences false"
    )
    stage1: Stage1Out | None = Field(description="stage 1's pose (T0); null with an initial_pose")
    stage2: Stage2Out | None = Field(
        None,
        description="the refinement (extra field): T0, its support, "
        "whether it was kept, the hypotheses; null when stage 2 did not run",
    )
    cloud_up: list[float] | None = Field(
        None, description="the unit up direction of the cloud's frame the registration ran with (extra "
        "field; only when options.cloud_up was given: the one given, or the one \"auto\" chose)"
    )  # fmt: skip
    timings_ms: dict[str, float | None]
    model: ModelInfo


class ErrorDetail(BaseModel):
    code: str
    message: str


class ErrorResponse(BaseModel):
    model_config = ConfigDict(json_schema_extra={"example": {"error": {"code": "invalid_input",
                              "message": "cloud [values]: 1 point(s) contain NaN or inf"}}})  # fmt: skip
    error: ErrorDetail


class VersionResponse(BaseModel):
    model_config = ConfigDict(protected_namespaces=())
    model: ModelInfo
    package: dict[str, str]
    bundle_format_version: int


class Health(BaseModel):
    status: Literal["ok", "loading", "failed"]
    detail: str | None = None


Solver = Literal["ransac", "weighted"]
