"""GRIP: Gaussian rendering as a cross-modal bridge for image-to-point-cloud registration.

The torch-free core: cameras and SE(3), image / depth / point-cloud I/O, dataset readers, the
synthetic RGB-D generator, the benchmark builder, metrics, PnP solvers and the NumPy Gaussian
splatter. Importing ``grip`` never imports torch (a test enforces it).
"""

from grip.errors import GripError, GripInputError

__version__ = "0.1.0"

__all__ = ["GripError", "GripInputError", "__version__"]
