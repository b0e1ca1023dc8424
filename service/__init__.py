"""The GRIP HTTP service (DESIGN §5): a FastAPI app around ``grip.Registrar`` (torch-free).

``service.app.create_app(settings)`` builds it; ``grip serve`` / ``python -m service.server`` run it with
uvicorn. Modules: settings (GRIP_* environment), schemas (fields and bodies), inputs (multipart -> checked
job), limits (body, pixels, points), pool (bounded workers), model (load + warm-up), metrics, middleware
(request id, access log, API key), errors (the JSON error body), logs (JSON lines)."""
