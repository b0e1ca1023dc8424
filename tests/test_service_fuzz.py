"""Property-based fuzzing (hypothesis) of the service's input parsers: for any bytes, the header readers and
decoders return a valid value or raise the errors the service turns into a 4xx (GripInputError / ApiError),
never anything that would become a 500. Bounded: 250 examples per property, no deadline (shared machine)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from grip import io  # noqa: E402
from grip.errors import GripInputError  # noqa: E402
from service.errors import ApiError  # noqa: E402
from service.limits import PNG_MAGIC, check_image_pixels, declared_points  # noqa: E402

EXPECTED = (GripInputError, ApiError)
FUZZ = settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# bytes that start like the formats the parsers recognise, then anything
PREFIXES = st.sampled_from([
    b"", PNG_MAGIC, PNG_MAGIC + b"\x00\x00\x00\rIHDR", b"\xff\xd8", b"\xff\xd8\xff\xc0", b"ply\n",
    b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n", b"\x93NUMPY\x01\x00", b"\x93NUMPY\x02\x00",
])  # fmt: skip
BLOBS = st.builds(lambda p, tail: p + tail, PREFIXES, st.binary(max_size=400))


@FUZZ
@given(BLOBS)
def test_image_header_reader_never_crashes(data):
    try:
        w, h = check_image_pixels(data, 10_000_000)
    except EXPECTED:
        return
    assert w > 0 and h > 0 and w * h <= 10_000_000


@FUZZ
@given(BLOBS)
def test_image_decoder_never_crashes(data):
    try:
        rgb = io.decode_image(data, "image")
    except EXPECTED:
        return
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3


@FUZZ
@given(BLOBS)
def test_cloud_header_and_decoder_never_crash(data):
    count = declared_points(data)
    assert count is None or count >= 0
    try:
        cloud = io.decode_cloud(data, "cloud")
    except EXPECTED:
        return
    assert cloud.ndim == 2 and cloud.shape[1] == 3 and np.isfinite(cloud).all()


@FUZZ
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1), st.binary(max_size=64))
def test_png_dimensions_are_read_from_the_header_alone(width, height, tail):
    data = PNG_MAGIC + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", width, height) + tail
    try:
        assert check_image_pixels(data, 4096 * 4096) == (width, height)
    except ApiError as exc:
        assert exc.status == 413 and width * height > 4096 * 4096
    except GripInputError:
        assert width == 0 or height == 0
