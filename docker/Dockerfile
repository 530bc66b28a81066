# biped-server image: the service, the command-line runner, the client and the viewer.
#
#   podman build -f docker/Dockerfile -t biped-server .            # from the repository root
#   docker build -f docker/Dockerfile -t biped-server .
#   ... --build-arg BASE_IMAGE=localhost/debian:bookworm           # a locally made base
#   ... --build-arg PREBUILT=DIR                                   # programs already built
#
# Stages: `viewer` vendors uPlot with npm (the page imports it from web/vendor/); `build`
# compiles with warnings as errors and runs the core tests; `runtime` holds only the runtime
# libraries, the three programs and the viewer. docs/deploy.md describes every setting.
#
# Two ways to the programs. By default the `build` stage installs Debian's toolchain and compiles
# them from source. With PREBUILT, the path in the build context of an installed tree built and
# tested on Debian 12 (`cmake --install BUILD_DIR --prefix DIR --strip`: DIR/bin/ holds
# biped-server, biped-sim and bipedctl), it installs nothing and compiles nothing: it takes the
# programs from there. scripts/test builds its image so, from build-test (docker/test.sh with
# BIPED_PREBUILT), in a tree it stages under docker/prebuilt/, which the ignore file otherwise
# leaves out of the context. (Debian 12's buildah 1.28 cannot choose a stage by an ARG: with
# `COPY --from=${X}`, or `FROM ${X}` left at its default, it skips the stage as unused and fails.
# An ARG in a COPY source works there and in Docker.)

ARG BASE_IMAGE=debian:bookworm-slim

# ---- viewer: web/vendor/ from the locked uPlot (npm ci runs tools/vendor.mjs as postinstall)
FROM ${BASE_IMAGE} AS viewer
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates nodejs npm \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src/web
COPY web/package.json web/package-lock.json ./
COPY web/tools/ tools/
# behind a TLS-intercepting proxy, give npm the proxy's CA bundle as the build secret
# `ca-certificates` (--secret id=ca-certificates,src=/etc/ssl/certs/ca-certificates.crt)
RUN --mount=type=secret,id=ca-certificates,required=false \
    if [ -s /run/secrets/ca-certificates ]; then \
      export NODE_EXTRA_CA_CERTS=/run/secrets/ca-certificates; \
    fi \
 && npm ci --no-audit --no-fund \
 && test -s vendor/uPlot.esm.js && test -s vendor/uPlot.min.css

# ---- build: Release, warnings as errors, the core tests; or, with PREBUILT, the programs given
FROM ${BASE_IMAGE} AS build
ENV DEBIAN_FRONTEND=noninteractive
# empty: compile from source; otherwise an installed tree in the build context (see the top)
ARG PREBUILT=""
RUN if [ -z "${PREBUILT}" ]; then \
      apt-get update \
      && apt-get install -y --no-install-recommends build-essential cmake pkg-config \
           libboost-dev libeigen3-dev nlohmann-json3-dev libprotobuf-dev protobuf-compiler \
           libspdlog-dev libfmt-dev libzstd-dev libgtest-dev libgmock-dev \
      && rm -rf /var/lib/apt/lists/*; \
    fi
WORKDIR /src
COPY CMakeLists.txt CMakePresets.json ./
COPY core/ core/
COPY proto/ proto/
COPY mcap/ mcap/
COPY server/ server/
COPY clients/ clients/
COPY tests/ tests/
# the given tree, or docker/prebuilt/ (only its README in a build context that leaves the
# trees out) when compiling, which then starts /out afresh
COPY ${PREBUILT:-docker/prebuilt}/ /out/
# parallel compile jobs (a Beast translation unit takes up to 800 MB)
ARG BUILD_JOBS=2
# the core tests (physics laws, the paper's experiments, sweeps, biped-sim's command line) take
# seconds; the server, client and browser suites run in scripts/test, not here. The server
# test executables are not built, so ctest's placeholders for them are excluded by name.
# A given tree was tested where it was built (scripts/test runs every test on build-test).
ARG CORE_TESTS="test_dynamics test_simulation test_no_allocation test_paper_claims test_params test_sweep test_biped_sim_cli"
RUN if [ -z "${PREBUILT}" ]; then \
      rm -rf /out \
      && cmake -S . -B /build -DCMAKE_BUILD_TYPE=Release -DBIPED_WERROR=ON \
           -DBIPED_BUILD_TESTS=ON -DBIPED_BUILD_BENCH=OFF \
      && cmake --build /build -j"${BUILD_JOBS}" --target biped-server biped-sim bipedctl ${CORE_TESTS} \
      && ctest --test-dir /build --output-on-failure -j"${BUILD_JOBS}" \
           --label-exclude 'server|clients|browser' --exclude-regex '_NOT_BUILT$' --no-tests=error \
      && cmake --install /build --prefix /out --strip; \
    fi \
 && for program in biped-server biped-sim bipedctl; do \
      [ -x "/out/bin/${program}" ] || { echo "no /out/bin/${program} (PREBUILT='${PREBUILT}')" >&2; exit 1; }; \
    done

# ---- runtime
FROM ${BASE_IMAGE} AS runtime
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update \
 && apt-get install -y --no-install-recommends libprotobuf32 libspdlog1.10 libfmt9 libzstd1 \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/log/apt /var/log/dpkg.log \
 && groupadd --system --gid 10001 biped \
 && useradd --system --uid 10001 --gid biped --home-dir /data --no-create-home \
      --shell /usr/sbin/nologin biped \
 && install -d -o biped -g biped -m 0755 /data
COPY --from=build /out/bin/ /usr/local/bin/
COPY docker/healthcheck.sh /usr/local/bin/biped-healthcheck
COPY web/index.html /usr/share/biped/web/
COPY web/css/ /usr/share/biped/web/css/
COPY web/js/ /usr/share/biped/web/js/
COPY --from=viewer /src/web/vendor/ /usr/share/biped/web/vendor/

# every flag of biped-server has a BIPED_* variable (biped-server --help); the image listens on
# every interface, since 127.0.0.1 inside a container is unreachable from outside it
ENV BIPED_BIND=0.0.0.0 \
    BIPED_PORT=8080 \
    BIPED_WEB_ROOT=/usr/share/biped/web \
    BIPED_LOG_LEVEL=info
LABEL org.opencontainers.image.title="biped-server" \
      org.opencontainers.image.description="Biped running simulation service: biped-server, biped-sim, bipedctl and the browser viewer"
USER 10001:10001
WORKDIR /data
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=5s --start-period=5s --retries=3 \
  CMD ["/usr/local/bin/biped-healthcheck"]
# SIGTERM: stop accepting, close every WebSocket with 1001 (going away), exit 0 within
# BIPED_SHUTDOWN_TIMEOUT seconds (default 5)
STOPSIGNAL SIGTERM
CMD ["biped-server"]
