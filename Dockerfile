# Multi-stage build: compile with the project's own set-up (which installs ONNX Runtime from
# the official PyPI wheel), then a slim non-root runtime with the artifacts built in.
FROM rust:1.95-bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-venv \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN bash scripts/setup.sh \
 && cargo build --release --locked \
 && mkdir -p /out \
 && cp target/release/cyclesafe /out/ \
 && cp -L .cache/onnxruntime/libonnxruntime.so /out/libonnxruntime.so

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libstdc++6 ca-certificates curl \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --create-home --home-dir /var/lib/cyclesafe cyclesafe
COPY --from=build /out/cyclesafe /usr/local/bin/cyclesafe
COPY --from=build /out/libonnxruntime.so /opt/onnxruntime/lib/libonnxruntime.so
ENV ORT_DYLIB_PATH=/opt/onnxruntime/lib/libonnxruntime.so
USER cyclesafe
WORKDIR /var/lib/cyclesafe
# Events and artifacts built into the image (synthetic data); mount volumes on
# /var/lib/cyclesafe/data and /var/lib/cyclesafe/artifacts to replace them.
RUN cyclesafe data ensure && cyclesafe precompute
# A non-loopback bind needs a token: `docker run -e CYCLESAFE_TOKEN=... IMAGE` (without one
# `serve` refuses to start and says so; CYCLESAFE_ALLOW_UNAUTHENTICATED=true serves it open).
ENV CYCLESAFE_BIND=0.0.0.0:8080
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=3s CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
CMD ["cyclesafe", "serve"]
