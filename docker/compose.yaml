# biped-server on one machine:
#   docker compose -f docker/compose.yaml up -d --build      (or podman-compose -f ...)
# then open http://127.0.0.1:8080/ (BIPED_HOST_PORT picks another host port).
# A sweep on the same machine, its table written to the data volume:
#   docker compose -f docker/compose.yaml run --rm biped-server \
#     biped-sim sweep /data/sweep.json --jobs 2 --out /data/results.csv
name: biped
services:
  biped-server:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        BASE_IMAGE: ${BIPED_BASE_IMAGE:-debian:bookworm-slim}
    image: biped-server:latest
    ports:
      - "${BIPED_HOST_PORT:-8080}:8080"
    # every biped-server flag has a BIPED_* variable (biped-server --help)
    environment:
      BIPED_BIND: 0.0.0.0
      BIPED_PORT: "8080"
      BIPED_LOG_LEVEL: info
      BIPED_SHUTDOWN_TIMEOUT: "10"
    # /data is the working directory: sweep files and the tables biped-sim writes
    volumes:
      - biped-data:/data
    restart: unless-stopped
    # SIGTERM closes every WebSocket with 1001 and exits 0 within BIPED_SHUTDOWN_TIMEOUT
    stop_signal: SIGTERM
    stop_grace_period: 15s
    healthcheck:
      test: ["CMD", "/usr/local/bin/biped-healthcheck"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 5s
    read_only: true
    tmpfs:
      - /tmp
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    ulimits:
      nofile:
        soft: 20000
        hard: 20000
volumes:
  biped-data:
