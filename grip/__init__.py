"""GRIP: Gaussian rendering as a cross-modal bridge for image-to-point-cloud registration.

The torch-free core: cameras and SE(3), image / depth / point-cloud I/O, dataset readers, the
synthetic RGB-D generator, the benchmark builder, metrics, PnP solvers and the NumPy Gaussian
splatter, the ONNX-bundle engine (``grip.Registrar``, imported on first use). Importing ``grip`` never
imports torch (a test enforces it).
"""

from typing import Any

from grip.errors import GripError, GripInputError

__version__ = "0.1.0"

__all__ = ["GripError", "GripInputError", "Registrar", "Registration", "__version__"]


def __getattr__(name: str) -> Any:
    """``grip.Registrar`` / ``grip.Registration`` without importing onnxruntime at ``import grip``."""
    if name == "Registrar":
        from grip.engine import Registrar

        return Registrar
    if name == "Registration":
        from grip.pipeline import Registration

        return Registration
    raise AttributeError(f"module 'grip' has no attribute {name!r}")
