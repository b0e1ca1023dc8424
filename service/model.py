"""The service's model: the bundle loaded into a :class:`grip.Registrar` off the event loop, then one warm-up
registration; ``/readyz`` is 200 only after both (status ``loading`` -> ``ready`` or ``failed``)."""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Literal

import numpy as np

from grip.errors import GripError
from grip.runtime.engine import Registrar
from service.errors import scrub

LOG = logging.getLogger("grip.service")
Status = Literal["loading", "ready", "failed"]


def warmup_inputs(input_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A textured image of the model's input size, a cloud box in front of the camera and K (seeded)."""
    h, w = input_hw
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    cloud = np.stack(
        [rng.uniform(-1.5, 1.5, 6000), rng.uniform(-1.0, 1.0, 6000), rng.uniform(2.0, 4.0, 6000)], 1
    )
    K = np.array([[float(w), 0.0, (w - 1) / 2.0], [0.0, float(w), (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return image, cloud.astype(np.float32), K


class ModelState:
    """Loads ``bundle`` with ``ort_threads`` onnxruntime threads (``guided_starts``, ``guided_screen``:
    replace the bundle's matching settings of those names when given); thread-safe status."""

    def __init__(
        self,
        bundle: Path,
        ort_threads: int | None,
        warmup: bool = True,
        guided_starts: int | None = None,
        guided_screen: int | None = None,
    ) -> None:
        self.bundle = Path(bundle)
        self.ort_threads = ort_threads
        self.warmup = warmup
        self.matching = {
            k: v
            for k, v in (("guided_starts", guided_starts), ("guided_screen", guided_screen))
            if v is not None
        }
        self.registrar: Registrar | None = None
        self.status: Status = "loading"
        self.detail: str | None = "loading the bundle"
        self._lock = threading.Lock()

    @property
    def ready(self) -> bool:
        return self.status == "ready"

    def load(self) -> None:
        """Blocking: load and warm up (run it on a thread)."""
        try:
            registrar = Registrar(self.bundle, intra_op_threads=self.ort_threads)
            if self.matching:
                registrar.replace_matching_settings(**self.matching)
            if self.warmup:
                image, cloud, K = warmup_inputs(registrar.spec.input_hw)
                pose = np.eye(4) if registrar.stages == 2 else None
                registrar.register(image, cloud, K, pose)
        except GripError as exc:
            self._set("failed", scrub(str(exc)))
            LOG.error("bundle failed to load: %s", exc)
            return
        except Exception as exc:  # noqa: BLE001 - anything else is a broken bundle or environment
            self._set("failed", f"bundle failed to load ({type(exc).__name__})")
            LOG.exception("bundle failed to load")
            return
        self.registrar = registrar
        self._set("ready", None)
        LOG.info("model ready: %s", registrar.model)

    def _set(self, status: Status, detail: str | None) -> None:
        with self._lock:
            self.status, self.detail = status, detail
