"""Service settings (pydantic-settings): every field from an environment variable ``GRIP_<NAME>``, e.g.
``GRIP_BUNDLE=/models/b GRIP_PORT=8080 GRIP_API_KEY=... grip serve``; ``grip serve``'s options override."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from grip.runtime.bundle import DEFAULT_BUNDLE


class Settings(BaseSettings):
    """Configuration of one service process (docs/service.md has the table)."""

    model_config = SettingsConfigDict(env_prefix="GRIP_", extra="ignore", frozen=True)

    bundle: Path = Field(DEFAULT_BUNDLE, description="ONNX bundle folder (default: the shipped one)")
    host: str = Field("127.0.0.1", description="address to bind")
    port: int = Field(8000, ge=0, le=65535, description="port to bind (0: any free port)")
    max_body_bytes: int = Field(64 * 1024 * 1024, gt=0, description="largest request body accepted")
    max_points: int = Field(2_000_000, gt=0, description="most cloud points accepted")
    max_image_pixels: int = Field(16_000_000, gt=0, description="most image pixels (width x height)")
    concurrency: int = Field(1, ge=1, description="registrations running at once (worker threads)")
    queue_size: int = Field(4, ge=0, description="registrations waiting for a worker; more -> 503")
    request_timeout_s: float = Field(60.0, gt=0, description="per-registration limit (queue + work) -> 504")
    ort_threads: int | None = Field(
        None,
        ge=1,
        description="onnxruntime intra-op threads, also the preprocessing's KD-tree threads "
        "(None: onnxruntime's default, all cores)",
    )
    api_key: SecretStr | None = Field(
        None, description="when set, required on every route but health/metrics"
    )
    guided_starts: int | None = Field(
        None,
        ge=1,
        le=8,
        description="stage 1's guided passes from up to this many starting poses "
        "(None: the bundle's matching.guided_starts; 1 is the fastest)",
    )
    guided_screen: int | None = Field(
        None,
        ge=0,
        description="with several starts: the guided passes each start runs before the best-supported one "
        "runs the rest (None: the bundle's matching.guided_screen; 0: every start every pass)",
    )
    log_level: Literal["debug", "info", "warning", "error"] = Field("info", description="log level")
    retry_after_s: int = Field(1, ge=1, description="Retry-After seconds sent with 503")
    warmup: bool = Field(True, description="run one registration before /readyz turns 200")
    drain_timeout_s: float = Field(
        2.0, ge=0, description="401 / early 503: seconds spent reading and dropping the unread upload first"
    )
    graceful_timeout_s: int = Field(
        5, ge=1, description="on SIGTERM: seconds in-flight requests get to finish before the exit"
    )
