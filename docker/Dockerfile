# GRIP registration service image (docs/deploy.md). Torch-free: the project's wheel with the `serve` extra
# only (numpy, scipy, opencv-python-headless, onnx, onnxruntime, fastapi, uvicorn, ...); the wheel carries the
# shipped ONNX bundle as package data (setup.py), the default of GRIP_BUNDLE.
#
#   docker/bootstrap-base.sh    # only where no registry is reachable: a local debian:bookworm-slim
#   DOCKER_BUILDKIT=1 docker build --network=host -f docker/Dockerfile -t grip-serve:0.1.0 \
#       --secret id=pip_cert,src=/etc/ssl/certs/ca-certificates.crt .
#
# The pip_cert secret is optional (a TLS-intercepting proxy's CA for pip); it is mounted for the RUN steps that
# download and never lands in a layer.

ARG BASE_IMAGE=debian:bookworm-slim

# ---- builder: the wheel, installed into /opt/venv with the runtime dependencies -------------------------
FROM ${BASE_IMAGE} AS builder
# Unpinned apt packages on purpose: the Debian release fixes python3's minor version, security updates roll.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv ca-certificates \
    && apt-get clean && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
# The runtime dependencies first, from pyproject.toml alone, so that a change of the sources reuses this layer.
COPY pyproject.toml ./
RUN --mount=type=secret,id=pip_cert \
    if [ -s /run/secrets/pip_cert ]; then export PIP_CERT=/run/secrets/pip_cert; fi; \
    python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['serve']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt
COPY README.md setup.py MANIFEST.in ./
COPY weights/default.bundle ./weights/default.bundle
COPY grip ./grip
COPY model ./model
COPY export ./export
COPY service ./service
RUN --mount=type=secret,id=pip_cert \
    if [ -s /run/secrets/pip_cert ]; then export PIP_CERT=/run/secrets/pip_cert; fi; \
    pip wheel --no-deps --wheel-dir /wheels . \
    && pip install "$(ls /wheels/grip_i2p-*.whl)[serve]"
# Trim what a server never runs (about 110 MB; docs/deploy.md has the sizes): the packages' own test suites,
# onnx's backend test data, the installers, and onnxruntime's C-API library (the Python binding is linked
# statically and never loads it; the import check below and the smoke test's registration prove the rest).
# (WORKDIR /tmp: the import check must see the installed packages, not the sources in /src.)
WORKDIR /tmp
RUN SP="$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" \
    && find "$SP" -depth -type d -name tests -exec rm -rf {} + \
    && rm -rf "$SP"/onnx/backend/test/data "$SP"/onnxruntime/capi/libonnxruntime.so.* \
    && pip uninstall -y setuptools pip \
    && python -c "import grip.runtime.engine, grip.client, service.app, onnxruntime, cv2, scipy.spatial" \
    && python -c "from grip.runtime.bundle import DEFAULT_BUNDLE as D, PACKAGED_BUNDLE as P, load_bundle; \
assert D == P, f'the wheel lacks the default bundle: {D}'; load_bundle(D, verify=True)" \
    && if python -c "import torch" 2>/dev/null; then echo "torch must not be in the runtime image" >&2; exit 1; fi

# ---- runtime: Debian's python3, the venv (with the bundle), a non-root user -----------------------------
FROM ${BASE_IMAGE} AS runtime
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 \
    && apt-get clean && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin \
    && groupadd --system --gid 10001 grip \
    && useradd --system --uid 10001 --gid grip --home-dir /nonexistent --no-create-home --shell /usr/sbin/nologin grip
COPY --from=builder /opt/venv /opt/venv
COPY docker/healthcheck.py /opt/grip/healthcheck.py

# GRIP_* are read by service/settings.py (docs/service.md); 0.0.0.0 so that a published port reaches it.
# GRIP_BUNDLE is unset: the packaged bundle; set it to a mounted folder to serve another.
# GRIP_GRACEFUL_TIMEOUT_S stays under `docker stop`'s default 10 s; raise both together (compose, k8s).
# ORT_DISABLE_TELEMETRY: onnxruntime 1.32 on Linux would otherwise set up its usage-telemetry uploader.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    ORT_DISABLE_TELEMETRY=1 \
    GRIP_HOST=0.0.0.0 \
    GRIP_PORT=8000 \
    GRIP_GRACEFUL_TIMEOUT_S=8

USER 10001:10001
WORKDIR /tmp
EXPOSE 8000
HEALTHCHECK --interval=5s --timeout=5s --start-period=30s --retries=3 \
    CMD ["/opt/venv/bin/python", "/opt/grip/healthcheck.py"]
# Exec form: grip (uvicorn) is PID 1 and receives SIGTERM itself; in-flight requests finish, then exit 0.
STOPSIGNAL SIGTERM
CMD ["grip", "serve"]
