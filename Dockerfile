# Multi-stage build: compile with the project's own set-up (which installs ONNX Runtime from
# the official PyPI wheel), then a slim non-root runtime with the artifacts built in.
#
# The base images are build arguments. The defaults are the public images; where those cannot
# be pulled, `scripts/docker-smoke.sh` makes local equivalents from Debian's packages and the
# Rust toolchain at hand and passes them here:
#   docker build --build-arg BUILD_IMAGE=... --build-arg RUNTIME_IMAGE=... .
# BUILD_IMAGE needs Debian 12 with Rust 1.92 or newer (cargo on PATH), a C compiler and
# python3-venv; RUNTIME_IMAGE needs Debian 12 with apt. In an image with rustup (the public
# rust image), rust-toolchain.toml applies: rustup fetches the pinned release on first use.
ARG BUILD_IMAGE=rust:1.95-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${BUILD_IMAGE} AS build
# The public rust image lacks python3-venv; a base that has it skips apt entirely.
RUN if ! python3 -c 'import ensurepip' 2>/dev/null; then \
      apt-get update \
      && apt-get install -y --no-install-recommends python3-venv \
      && rm -rf /var/lib/apt/lists/*; \
    fi
WORKDIR /src
COPY . .
# The release profile keeps line tables for profiling; the image drops them (most of the binary).
# Its symbols stay, so a backtrace still names the functions.
RUN bash scripts/setup.sh \
 && cargo build --release --locked \
 && mkdir -p /out \
 && cp target/release/cyclesafe /out/ \
 && strip --strip-debug /out/cyclesafe \
 && cp -L .cache/onnxruntime/libonnxruntime.so /out/libonnxruntime.so

FROM ${RUNTIME_IMAGE}
RUN apt-get update \
 && apt-get install -y --no-install-recommends libstdc++6 ca-certificates curl \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --create-home --home-dir /var/lib/cyclesafe cyclesafe
COPY --from=build /out/cyclesafe /usr/local/bin/cyclesafe
COPY --from=build /out/libonnxruntime.so /opt/onnxruntime/lib/libonnxruntime.so
ENV ORT_DYLIB_PATH=/opt/onnxruntime/lib/libonnxruntime.so
USER cyclesafe
WORKDIR /var/lib/cyclesafe
# The synthetic events and the artifacts are built into the image. The store (events, jobs,
# evaluation runs) lives on the volume below, where the default store.url
# (sqlite://data/cyclesafe.sqlite) puts it: a new named volume starts as a copy of the image's
# store, and what is written to it outlives the container. Mount a volume on
# /var/lib/cyclesafe/artifacts to serve other artifacts.
RUN mkdir -p data && cyclesafe data ensure && cyclesafe precompute
VOLUME ["/var/lib/cyclesafe/data"]
# A non-loopback bind needs a token: `docker run -e CYCLESAFE_TOKEN=... IMAGE` (without one
# `serve` refuses to start and says so; CYCLESAFE_ALLOW_UNAUTHENTICATED=true serves it open).
ENV CYCLESAFE_BIND=0.0.0.0:8080
EXPOSE 8080
# The check follows CYCLESAFE_BIND's port, so a container started on another port stays healthy.
HEALTHCHECK --interval=30s --timeout=3s --start-period=10s \
  CMD bind="${CYCLESAFE_BIND:-0.0.0.0:8080}"; curl -fsS "http://127.0.0.1:${bind##*:}/healthz" || exit 1
CMD ["cyclesafe", "serve"]
