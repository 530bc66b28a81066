#!/bin/bash
# The image's health check: GET /healthz on the server's own port over loopback, with bash's
# /dev/tcp so the image needs no HTTP client. Exit 0 only on HTTP 200.
# The port is BIPED_PORT (the image's default 8080): set the port by that variable, not by the
# --port flag, or the check will ask the wrong port.
set -euo pipefail
port=${BIPED_PORT:-8080}
exec 3<>"/dev/tcp/127.0.0.1/${port}"
printf 'GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n' >&3
IFS= read -r -t "${BIPED_HEALTHCHECK_TIMEOUT:-3}" status <&3
[[ $status == "HTTP/1.1 200 "* ]]
