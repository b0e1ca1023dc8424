"""GRIP: Gaussian rendering as a cross-modal bridge for image-to-point-cloud registration.

Torch-free, one folder per job (DESIGN §2):

- the core, at the top: ``errors``, ``geometry`` (cameras, SE(3)), ``io`` (images, depth, clouds),
  ``metrics``, ``pnp/`` (PnP solvers), ``splat`` (the NumPy Gaussian splatter), ``viz`` (pictures),
  ``client`` (the HTTP client);
- ``data/``: dataset readers, the benchmark builder, the synthetic generator, the toy room;
- ``runtime/``: preprocessing, the ONNX bundle and engine (``grip.Registrar``, imported on first use),
  matching, pose, the response JSON;
- ``cli/``: the ``grip`` command line, the demo, ``grip bench pipeline``;
- ``loadtest/``: ``grip loadtest``.

Imports go one way: core <- data / runtime <- cli / loadtest. Importing ``grip`` never imports torch (a
test enforces it).
"""

from typing import Any

from grip.errors import GripError, GripInputError

__version__ = "0.1.0"

__all__ = ["GripError", "GripInputError", "Registrar", "Registration", "__version__"]


def __getattr__(name: str) -> Any:
    """``grip.Registrar`` / ``grip.Registration`` without importing onnxruntime at ``import grip``."""
    if name == "Registrar":
        from grip.runtime.engine import Registrar

        return Registrar
    if name == "Registration":
        from grip.runtime.pipeline import Registration

        return Registration
    raise AttributeError(f"module 'grip' has no attribute {name!r}")
