"""The multipart request of ``POST /register`` (DESIGN §5) -> a checked :class:`Job`, then decoded arrays.

Cheap checks run on the event loop before a worker is taken: the fields' JSON (intrinsics, initial_pose,
options), the image header (format, pixel limit: decompression bombs never reach the decoder, the principal
point inside the image) and the cloud header (format, point limit). Decoding runs in the worker
(:func:`decode`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError
from starlette.datastructures import FormData, UploadFile

from grip import geometry, io
from grip.errors import GripInputError
from service.errors import ApiError, from_input_error, scrub
from service.limits import check_image_pixels, check_points, declared_points
from service.schemas import InitialPose, Intrinsics, Options
from service.settings import Settings

M = TypeVar("M", bound=BaseModel)
FIELDS = ("image", "cloud", "intrinsics", "initial_pose", "options")
MAX_ABS_COORDINATE = 1e5  # metres: beyond it the voxel grid's integer keys overflow


@dataclass(frozen=True)
class Job:
    image: bytes
    cloud: bytes
    width: int
    height: int
    K: np.ndarray
    initial_pose: np.ndarray | None
    options: Options


def invalid(message: str) -> ApiError:
    return ApiError(422, "invalid_input", scrub(message))


def _json_field(form: FormData, name: str, model: type[M], wrap: str | None = None) -> M | None:
    value = form.get(name)
    if value is None:
        return None
    if isinstance(value, UploadFile):
        raise invalid(f"{name}: must be a JSON form field, not a file")
    try:
        data: Any = json.loads(value)
    except (ValueError, RecursionError):
        raise invalid(f"{name}: not valid JSON") from None
    try:
        return model.model_validate({wrap: data} if wrap else data)
    except ValidationError as exc:
        parts = []
        for e in exc.errors()[:4]:
            loc = ".".join(str(x) for x in e["loc"] if x != wrap)
            parts.append(f"{loc or 'value'}: {e['msg']}")
        raise invalid(f"{name}: " + "; ".join(parts)) from None


async def _file_field(form: FormData, name: str) -> bytes:
    value = form.get(name)
    if value is None:
        raise invalid(f"missing the '{name}' file field")
    if not isinstance(value, UploadFile):
        raise invalid(f"{name}: must be a file part (multipart filename=...)")
    data = await value.read()
    if not data:
        raise ApiError(400, "undecodable", f"{name}: empty file")
    return data


def principal_point_inside(intr: Intrinsics, width: int, height: int) -> None:
    """cx in [-0.5, W - 0.5], cy in [-0.5, H - 0.5] (pixel centres at integers, DESIGN §3)."""
    if not (-0.5 <= intr.cx <= width - 0.5 and -0.5 <= intr.cy <= height - 0.5):
        raise invalid(
            f"intrinsics: principal point ({intr.cx}, {intr.cy}) lies outside the {width}x{height} image"
        )


async def parse(form: FormData, settings: Settings) -> Job:
    """The checked job of a parsed multipart form (ApiError otherwise)."""
    unknown = sorted(set(form.keys()) - set(FIELDS))
    if unknown:
        raise invalid(f"unknown form field(s) {unknown}; expected {list(FIELDS)}")
    image = await _file_field(form, "image")
    cloud = await _file_field(form, "cloud")
    intr = _json_field(form, "intrinsics", Intrinsics)
    if intr is None:
        raise invalid('missing the \'intrinsics\' field (JSON {"fx", "fy", "cx", "cy"})')
    pose_field = _json_field(form, "initial_pose", InitialPose, wrap="T")
    options = _json_field(form, "options", Options) or Options()
    try:
        width, height = check_image_pixels(image, settings.max_image_pixels)
        if io.cloud_format(cloud) is None:
            raise GripInputError("cloud", "not a PLY or .npy point cloud", code="unsupported_format")
        pose = None if pose_field is None else geometry.validate_pose(np.array(pose_field.T), "initial_pose")
    except GripInputError as exc:
        raise from_input_error(exc) from None
    principal_point_inside(intr, width, height)
    check_points(declared_points(cloud), settings.max_points)
    K = np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])
    return Job(image, cloud, width, height, K, pose, options)


def decode(job: Job, settings: Settings) -> tuple[np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, cloud (N, 3)) of a job (worker thread; GripInputError / ApiError)."""
    rgb = io.decode_image(job.image, "image")
    if rgb.shape[:2] != (job.height, job.width):
        raise ApiError(400, "undecodable", "image: decoded size differs from its header")
    cloud = io.decode_cloud(job.cloud, "cloud")
    check_points(len(cloud), settings.max_points)
    if len(cloud) and float(np.abs(cloud).max()) > MAX_ABS_COORDINATE:
        raise invalid(f"cloud: coordinates must lie within +-{MAX_ABS_COORDINATE:g} m")
    return rgb, cloud
