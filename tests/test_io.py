import numpy as np
import pytest

from grip import io
from grip.errors import GripInputError


@pytest.fixture
def pts():
    return np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)


@pytest.mark.parametrize(
    "kw", [dict(binary=False), dict(binary=True), dict(binary=True, big_endian=True), dict(double=True)]
)
def test_ply_roundtrip_all_encodings(tmp_path, pts, kw):
    path = tmp_path / "c.ply"
    io.write_ply(path, pts, **kw)
    np.testing.assert_allclose(io.read_cloud(path), pts, rtol=1e-6)


def test_ply_extra_properties_are_ignored(tmp_path, pts):
    path = tmp_path / "c.ply"
    colors = np.arange(150, dtype=np.uint8).reshape(50, 3)
    io.write_ply(path, pts, colors=colors, binary=True)
    np.testing.assert_allclose(io.read_cloud(path), pts)
    io.write_ply(path, pts, colors=colors, binary=False)
    np.testing.assert_allclose(io.read_cloud(path), pts, rtol=1e-6)


def test_ply_property_order_and_face_element(tmp_path):
    text = (
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 2\nproperty float nx\n"
        "property float z\nproperty float y\nproperty float x\nelement face 1\n"
        "property list uchar int vertex_indices\nend_header\n0 3 2 1\n0 6 5 4\n3 0 1 1\n"
    )
    path = tmp_path / "c.ply"
    path.write_text(text)
    np.testing.assert_allclose(io.read_cloud(path), [[1, 2, 3], [4, 5, 6]])


def test_truncated_binary_ply_names_the_file(tmp_path, pts):
    path = tmp_path / "trunc.ply"
    io.write_ply(path, pts, binary=True)
    path.write_bytes(path.read_bytes()[:-20])
    with pytest.raises(GripInputError, match=r"trunc\.ply.*truncated"):
        io.read_cloud(path)


def test_nan_points_rejected(tmp_path, pts):
    pts[3, 1] = np.nan
    path = tmp_path / "nan.npy"
    np.save(path, pts)
    with pytest.raises(GripInputError, match=r"nan\.npy.*NaN"):
        io.read_cloud(path)


def test_npy_wrong_dtype_and_shape(tmp_path):
    np.save(tmp_path / "i.npy", np.zeros((4, 3), np.int32))
    with pytest.raises(GripInputError, match="dtype"):
        io.read_cloud(tmp_path / "i.npy")
    np.save(tmp_path / "s.npy", np.zeros((4, 2), np.float32))
    with pytest.raises(GripInputError, match=r"\(N, 3\)"):
        io.read_cloud(tmp_path / "s.npy")
    np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(GripInputError, match="npy"):
        io.read_cloud(tmp_path / "o.npy")


def test_unknown_cloud_format(tmp_path):
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(GripInputError, match="PLY or .npy"):
        io.read_cloud(tmp_path / "x.xyz")
    with pytest.raises(GripInputError, match="cannot read"):
        io.read_cloud(tmp_path / "missing.ply")


def test_image_roundtrip_png_jpeg_and_errors(tmp_path):
    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[..., 0] = 255  # pure red must stay red (RGB, not BGR)
    io.write_image(tmp_path / "a.png", rgb)
    np.testing.assert_array_equal(io.read_image(tmp_path / "a.png"), rgb)
    io.write_image(tmp_path / "a.jpg", rgb)
    back = io.read_image(tmp_path / "a.jpg")
    assert back.shape == (20, 30, 3) and back[..., 0].mean() > 240 and back[..., 2].mean() < 15
    gray = io.decode_image((tmp_path / "a.png").read_bytes())
    assert gray.dtype == np.uint8
    (tmp_path / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"junk")
    with pytest.raises(GripInputError, match="decoded"):
        io.read_image(tmp_path / "bad.png")
    (tmp_path / "t.txt").write_text("hello")
    with pytest.raises(GripInputError, match="PNG or JPEG"):
        io.read_image(tmp_path / "t.txt")


def test_depth_roundtrip_and_invalid_values(tmp_path):
    d = np.array([[0.0, 1.2345], [6.5, 2.0]], np.float32)
    io.write_depth(tmp_path / "d.png", d)
    back = io.read_depth(tmp_path / "d.png", max_depth=6.0)
    np.testing.assert_allclose(back, [[0, 1.234], [0, 2.0]], atol=1e-3)  # mm quantisation, >6 m invalid
    import cv2

    cv2.imwrite(str(tmp_path / "r.png"), np.array([[65535, 5000]], np.uint16))
    np.testing.assert_allclose(io.read_depth(tmp_path / "r.png", scale=5000), [[0, 1.0]])
    cv2.imwrite(str(tmp_path / "8.png"), np.zeros((2, 2), np.uint8))
    with pytest.raises(GripInputError, match="16-bit"):
        io.read_depth(tmp_path / "8.png")


def test_read_matrix_errors(tmp_path):
    (tmp_path / "p.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(GripInputError, match="9 numbers|3x3"):
        io.read_matrix(tmp_path / "p.txt", (3, 3))
    (tmp_path / "q.txt").write_text("1 0 x")
    with pytest.raises(GripInputError, match="non-numeric"):
        io.read_matrix(tmp_path / "q.txt", (1, 3))
