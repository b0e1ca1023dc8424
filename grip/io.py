"""Image, depth and point-cloud I/O. Every reader validates and raises GripInputError naming the file.

- Colour images: PNG / JPEG -> (H,W,3) uint8 RGB.
- Depth: 16-bit PNG -> (H,W) float32 metres (``scale`` units per metre), invalid = 0.
- Point clouds: PLY (ASCII, binary little/big endian; float/double x y z; other properties ignored)
  and ``.npy`` float (N,3) (loaded with ``allow_pickle=False``).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cv2
import numpy as np

from grip import geometry
from grip.errors import GripInputError

PathLike = str | os.PathLike

# ----------------------------------------------------------------------------- images
_IMAGE_MAGIC = {b"\x89PNG\r\n\x1a\n": "png", b"\xff\xd8\xff": "jpeg"}


def image_format(data: bytes) -> str | None:
    """'png' / 'jpeg' from the magic bytes, or None."""
    for magic, name in _IMAGE_MAGIC.items():
        if data[: len(magic)] == magic:
            return name
    return None


def decode_image(data: bytes, source: str = "image") -> np.ndarray:
    """Decode PNG/JPEG bytes -> (H,W,3) uint8 RGB. Grayscale is expanded, alpha dropped, 16-bit scaled."""
    if not data:
        raise GripInputError(source, "empty image data", code="undecodable")
    if image_format(data) is None:
        raise GripInputError(source, "not a PNG or JPEG image", code="unsupported_format")
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise GripInputError(
            source, "image data could not be decoded (truncated or corrupt)", code="undecodable"
        )
    if img.dtype == np.uint16:
        img = (img / 257.0 + 0.5).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def read_image(path: PathLike) -> np.ndarray:
    """Read a PNG/JPEG file -> (H,W,3) uint8 RGB."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise GripInputError(
            str(path), f"cannot read file: {exc.strerror or exc}", code="not_found"
        ) from None
    return decode_image(data, source=str(path))


def write_image(path: PathLike, rgb: np.ndarray) -> None:
    """Write (H,W,3) uint8 RGB (or (H,W) gray) as PNG/JPEG by extension. PNG output is deterministic."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8:
        raise GripInputError(str(path), f"image to write must be uint8, got {rgb.dtype}", field="dtype")
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
    if not cv2.imwrite(str(path), img):
        raise GripInputError(str(path), "could not write image (unknown extension or unwritable path)")


# ----------------------------------------------------------------------------- depth
def read_depth(path: PathLike, scale: float = 1000.0, max_depth: float | None = None) -> np.ndarray:
    """16-bit depth PNG -> (H,W) float32 metres; 0 and 65535 (7-Scenes' invalid) become 0.

    ``scale`` is raw units per metre (1000 for mm, 5000 for TUM); values beyond ``max_depth`` become 0.
    """
    path = Path(path)
    if not path.is_file():
        raise GripInputError(str(path), "depth file does not exist", code="not_found")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise GripInputError(str(path), "depth image could not be decoded", code="undecodable")
    if raw.ndim != 2:
        raise GripInputError(str(path), f"depth must be single-channel, got shape {raw.shape}", field="shape")
    if raw.dtype != np.uint16:
        raise GripInputError(str(path), f"depth must be 16-bit, got {raw.dtype}", field="dtype")
    depth = raw.astype(np.float32) / np.float32(scale)
    depth[(raw == 0) | (raw == 65535)] = 0.0
    if max_depth is not None:
        depth[depth > max_depth] = 0.0
    return depth


def write_depth(path: PathLike, depth_m: np.ndarray, scale: float = 1000.0) -> None:
    """(H,W) metres -> 16-bit PNG (rounded to 1/scale m; invalid and out-of-range values -> 0)."""
    d = np.asarray(depth_m, dtype=np.float64) * scale
    d = np.where(np.isfinite(d) & (d > 0) & (d < 65535), np.rint(d), 0).astype(np.uint16)
    if not cv2.imwrite(str(path), d):
        raise GripInputError(str(path), "could not write depth PNG")


# ----------------------------------------------------------------------------- point clouds
def validate_points(points: np.ndarray, source: str = "cloud", min_points: int = 1) -> np.ndarray:
    """Check an (N,3) finite float array with at least ``min_points`` rows; returns float32 (N,3)."""
    arr = np.asarray(points)
    if arr.dtype.kind not in "fiu":
        raise GripInputError(source, f"points must be numeric, got dtype {arr.dtype}", field="dtype")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise GripInputError(source, f"points must have shape (N, 3), got {arr.shape}", field="shape")
    if len(arr) < min_points:
        raise GripInputError(source, f"need at least {min_points} points, got {len(arr)}", field="count")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        bad = int((~np.isfinite(arr).all(axis=1)).sum())
        raise GripInputError(source, f"{bad} point(s) contain NaN or inf", field="values")
    return np.ascontiguousarray(arr, dtype=np.float32)


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def _parse_ply_header(data: bytes, source: str):
    """-> (format, vertex count, vertex properties [(name, dtype)], elements before vertex, body offset)."""
    if not data.startswith(b"ply"):
        raise GripInputError(
            source, "not a PLY file (missing 'ply' magic)", field="header", code="unsupported_format"
        )
    end = data.find(b"end_header")
    if end < 0:
        raise GripInputError(source, "PLY header has no 'end_header'", field="header", code="undecodable")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list]] = []
    for line in lines[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise GripInputError(
                    source, f"unknown PLY format line {line!r}", field="header", code="unsupported_format"
                )
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise GripInputError(
                    source, f"bad PLY element line {line!r}", field="header", code="undecodable"
                )
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise GripInputError(
                    source, "PLY property before any element", field="header", code="undecodable"
                )
            if tok[1] == "list":
                if len(tok) != 5 or tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise GripInputError(
                        source, f"bad PLY list property {line!r}", field="header", code="undecodable"
                    )
                elements[-1][2].append((tok[4], ("list", _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])))
            else:
                if len(tok) != 3 or tok[1] not in _PLY_TYPES:
                    raise GripInputError(
                        source, f"bad PLY property {line!r}", field="header", code="undecodable"
                    )
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
    if fmt is None:
        raise GripInputError(source, "PLY header has no format line", field="header", code="undecodable")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise GripInputError(source, "PLY has no 'vertex' element", field="header", code="undecodable")
    vi = names.index("vertex")
    count, props = elements[vi][1], elements[vi][2]
    pnames = [p[0] for p in props]
    for axis in "xyz":
        if axis not in pnames:
            raise GripInputError(
                source, f"PLY vertex has no '{axis}' property", field="header", code="undecodable"
            )
    if any(isinstance(p[1], tuple) for p in props):
        raise GripInputError(
            source, "list properties on vertices are not supported", field="header", code="unsupported_format"
        )
    return fmt, count, props, elements[:vi], body_start


def parse_ply(data: bytes, source: str = "cloud.ply") -> np.ndarray:
    """PLY bytes -> (N,3) float32 xyz of the vertex element. Extra properties are ignored."""
    fmt, count, props, before, off = _parse_ply_header(data, source)
    if fmt == "ascii":
        lines = data[off:].decode("ascii", errors="replace").splitlines()
        skip = sum(e[1] for e in before)
        rows = [ln for ln in lines[skip : skip + count + 1] if ln.strip()][:count]
        if len(rows) < count:
            raise GripInputError(
                source,
                f"truncated PLY: header says {count} vertices, found {len(rows)}",
                field="body",
                code="undecodable",
            )
        try:
            table = np.array([r.split()[: len(props)] for r in rows], dtype=np.float64)
        except ValueError:
            raise GripInputError(
                source,
                "PLY vertex rows are not all numbers with one value per property",
                field="body",
                code="undecodable",
            ) from None
        cols = [p[0] for p in props]
        xyz = table[:, [cols.index("x"), cols.index("y"), cols.index("z")]]
    else:
        if before:
            raise GripInputError(
                source,
                "binary PLY with elements before 'vertex' is not supported",
                field="header",
                code="unsupported_format",
            )
        endian = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(name, endian + t) for name, t in props])
        need = count * dtype.itemsize
        if len(data) - off < need:
            raise GripInputError(
                source,
                f"truncated PLY: header says {count} vertices ({need} bytes), "
                f"body has {len(data) - off} bytes",
                field="body",
                code="undecodable",
            )
        table = np.frombuffer(data, dtype=dtype, count=count, offset=off)
        xyz = np.stack([table["x"], table["y"], table["z"]], axis=1).astype(np.float64)
    return validate_points(xyz, source)


def parse_npy(data: bytes, source: str = "cloud.npy") -> np.ndarray:
    """.npy bytes (float (N,3), no pickle) -> (N,3) float32."""
    import io as _io

    try:
        arr = np.load(_io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:
        raise GripInputError(source, f"not a valid .npy array ({exc})", code="undecodable") from None
    except Exception as exc:  # truncated headers raise various errors inside numpy
        raise GripInputError(
            source, f"not a valid .npy array ({type(exc).__name__})", code="undecodable"
        ) from None
    if arr.dtype.kind != "f":
        raise GripInputError(source, f".npy cloud must be float32/float64, got {arr.dtype}", field="dtype")
    return validate_points(arr, source)


def cloud_format(data: bytes, filename: str | None = None) -> str | None:
    """'ply' / 'npy' from magic bytes (the file name is only a fallback hint), or None."""
    if data.startswith(b"ply"):
        return "ply"
    if data.startswith(b"\x93NUMPY"):
        return "npy"
    return None


def decode_cloud(data: bytes, source: str = "cloud") -> np.ndarray:
    """PLY or .npy bytes -> (N,3) float32, format from the magic bytes."""
    fmt = cloud_format(data)
    if fmt == "ply":
        return parse_ply(data, source)
    if fmt == "npy":
        return parse_npy(data, source)
    raise GripInputError(source, "not a PLY or .npy point cloud", code="unsupported_format")


def read_cloud(path: PathLike) -> np.ndarray:
    """Read a ``.ply`` or ``.npy`` point cloud -> (N,3) float32."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise GripInputError(
            str(path), f"cannot read file: {exc.strerror or exc}", code="not_found"
        ) from None
    return decode_cloud(data, str(path))


def write_ply(
    path: PathLike,
    points: np.ndarray,
    *,
    binary: bool = True,
    big_endian: bool = False,
    double: bool = False,
    colors: np.ndarray | None = None,
) -> None:
    """Write (N,3) points (and optional (N,3) uint8 colours) as PLY (binary LE/BE or ASCII)."""
    pts = np.asarray(points, dtype=np.float64 if double else np.float32)
    t = "double" if double else "float"
    fmt = ("binary_big_endian" if big_endian else "binary_little_endian") if binary else "ascii"
    header = [
        "ply",
        f"format {fmt} 1.0",
        f"element vertex {len(pts)}",
        f"property {t} x",
        f"property {t} y",
        f"property {t} z",
    ]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")
    with open(path, "wb") as fh:
        fh.write(head)
        if binary:
            e = ">" if big_endian else "<"
            fields = [
                ("x", e + pts.dtype.str[1:]),
                ("y", e + pts.dtype.str[1:]),
                ("z", e + pts.dtype.str[1:]),
            ]
            if colors is not None:
                fields += [("r", "u1"), ("g", "u1"), ("b", "u1")]
            rec = np.empty(len(pts), dtype=fields)
            rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
            if colors is not None:
                c = np.asarray(colors, dtype=np.uint8)
                rec["r"], rec["g"], rec["b"] = c[:, 0], c[:, 1], c[:, 2]
            fh.write(rec.tobytes())
        else:
            for i, p in enumerate(pts):
                row = " ".join(repr(float(x)) for x in p)
                if colors is not None:
                    row += " " + " ".join(str(int(c)) for c in colors[i])
                fh.write((row + "\n").encode("ascii"))


def read_matrix(path: PathLike, shape: tuple[int, int], what: str = "matrix") -> np.ndarray:
    """Read a whitespace-separated text matrix of a given shape (pose.txt, camera-intrinsics.txt)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise GripInputError(
            str(path), f"cannot read {what}: {exc.strerror or exc}", code="not_found"
        ) from None
    try:
        vals = np.array(text.split(), dtype=np.float64)
    except ValueError:
        raise GripInputError(str(path), f"{what} contains non-numeric text", field="values") from None
    if vals.size != shape[0] * shape[1]:
        raise GripInputError(
            str(path), f"{what} must have {shape[0]}x{shape[1]} numbers, found {vals.size}", field="shape"
        )
    if not np.all(np.isfinite(vals)):
        raise GripInputError(str(path), f"{what} contains NaN or inf", field="values")
    return vals.reshape(shape)


# ----------------------------------------------------------------------------- intrinsics and poses
def _numbers(text: str, source: str, what: str) -> np.ndarray:
    """The numbers of ``text`` separated by white space, commas or JSON brackets (float64)."""
    fields = [x for x in re.split(r"[\s,\[\]]+", text.strip()) if x]
    try:
        vals = np.array(fields, dtype=np.float64)
    except ValueError:
        raise GripInputError(source, f"non-numeric text in the {what}", field="values") from None
    if not np.all(np.isfinite(vals)):
        raise GripInputError(source, f"NaN or inf in the {what}", field="values")
    return vals


def _file_text(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        problem = getattr(exc, "strerror", None) or exc
        raise GripInputError(str(path), f"cannot read {what}: {problem}", code="not_found") from None


def parse_intrinsics(spec: str, source: str = "intrinsics") -> np.ndarray:
    """Camera intrinsics -> K (3,3) float64 (validated: finite, positive focals, last row [0 0 1]) from
    ``"fx,fy,cx,cy"``, a JSON object ``{"fx", "fy", "cx", "cy"}`` or a text file holding a 3x3 K
    (camera-intrinsics.txt) or the four numbers. ``source`` names the option in errors about a literal."""
    text = spec.strip()
    path = Path(text)
    if text.startswith("{"):
        try:
            d = json.loads(text)
            vals = np.array([float(d[k]) for k in ("fx", "fy", "cx", "cy")])
        except (ValueError, KeyError, TypeError) as exc:
            raise GripInputError(source, f"expected {{fx, fy, cx, cy}} ({exc})", field="values") from None
    elif path.is_file() or "," not in text:  # a file (fx,fy,cx,cy always has commas)
        source = str(path)
        vals = _numbers(_file_text(path, "intrinsics"), source, "intrinsics")
    else:
        vals = _numbers(text, source, "intrinsics")
    if vals.size == 4:
        K = np.array([[vals[0], 0.0, vals[2]], [0.0, vals[1], vals[3]], [0.0, 0.0, 1.0]])
    elif vals.size == 9:
        K = vals.reshape(3, 3)
    else:
        raise GripInputError(
            source, f"intrinsics need fx,fy,cx,cy or a 3x3 K (9 numbers), found {vals.size}", field="shape"
        )
    return geometry.validate_intrinsics(K, source)


def read_pose(path: PathLike, what: str = "pose") -> np.ndarray:
    """A 4x4 rigid pose from a text file (16 numbers, white space / commas, or a JSON 4x4 list) -> (4,4)
    float64, validated (grip.geometry.validate_pose: rotation re-orthonormalised within 1e-3)."""
    path = Path(path)
    vals = _numbers(_file_text(path, what), str(path), what)
    if vals.size != 16:
        raise GripInputError(str(path), f"{what} must have 4x4 numbers, found {vals.size}", field="shape")
    return geometry.validate_pose(vals.reshape(4, 4), str(path))
