# docker compose -f docker/compose.yaml up -d     (then: curl -s 127.0.0.1:8000/readyz)
# One replica on 127.0.0.1:8000 with the same limits as the Kubernetes Deployment (docker/k8s). Build the
# image first with `make docker` (docker/build.sh: local base image, a proxy's CA as a build secret); the
# build section below is for machines where `docker compose build` can pull debian:bookworm-slim.
# Several replicas: `docker compose up -d --scale grip=3` needs the port mapping removed and a proxy in front.
name: grip
services:
  grip:
    image: grip-serve:0.1.0
    build:
      context: ..
      dockerfile: docker/Dockerfile
    user: "10001:10001"
    environment:
      GRIP_HOST: 0.0.0.0
      GRIP_PORT: "8000"
      GRIP_CONCURRENCY: "1"
      GRIP_ORT_THREADS: "1"
      GRIP_GRACEFUL_TIMEOUT_S: "25"
      # GRIP_API_KEY: change-me
      # GRIP_BUNDLE: /models/my.bundle     # with the volume below
    # volumes:
    #   - ./my.bundle:/models/my.bundle:ro
    ports:
      - "127.0.0.1:8000:8000"
    # SIGTERM first; in-flight registrations get GRIP_GRACEFUL_TIMEOUT_S, compose waits 30 s before SIGKILL
    stop_signal: SIGTERM
    stop_grace_period: 30s
    read_only: true
    tmpfs:
      - /tmp
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    deploy:
      resources:
        reservations:
          cpus: "1"
          memory: 768M
        limits:
          cpus: "2"
          memory: 1536M
    restart: unless-stopped
