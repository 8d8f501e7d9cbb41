# syntax=docker/dockerfile:1
#
# The flyby binary in a small Debian image, for the server and the workers.
# Build at the repository root (the build context):
#
#   docker build -f deploy/Dockerfile -t flyby:latest .
#
# Server (the default command; its database goes in the volume):
#
#   docker run -d --name flyby-server -p 8080:8080 -v flyby-data:/var/lib/flyby \
#     -e FLYBY_USER_TOKEN -e FLYBY_WORKER_TOKEN flyby:latest
#
# Worker (on a GPU node add `--gpus 1` and `--backend gpu`; `auto` falls back
# to the CPU when no GPU is visible):
#
#   docker run -d -e FLYBY_SERVER=http://HOST:8080 -e FLYBY_WORKER_TOKEN \
#     flyby:latest worker --concurrency 1 --grace-s 120
#
# `docker stop` sends SIGTERM; give a worker more than its grace period:
# `docker stop -t 180`.

FROM rust:1.95-bookworm AS builder
WORKDIR /src
COPY . .
# The registry and target caches survive between builds (BuildKit); the
# binary is copied out of the cached target directory.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p flyby-cli \
    && install -m 0755 target/release/flyby /usr/local/bin/flyby

FROM debian:bookworm-slim
# ca-certificates: workers may reach the server over https. libvulkan1: the
# Vulkan loader of the GPU backend (the driver's ICD comes from the host: the
# NVIDIA container toolkit mounts it when the "graphics" capability is asked
# for, below). The versions are not pinned: bookworm's security updates
# replace them.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates libvulkan1 \
    && rm -rf /var/lib/apt/lists/*
ENV NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics
RUN groupadd --system --gid 10001 flyby \
    && useradd --system --uid 10001 --gid flyby --home-dir /var/lib/flyby \
       --no-create-home --shell /usr/sbin/nologin flyby \
    && install -d -o flyby -g flyby -m 0750 /var/lib/flyby
COPY --from=builder /usr/local/bin/flyby /usr/local/bin/flyby
# Example studies, vehicles, catalogues and server.toml: relative paths such
# as configs/studies/quickstart.toml resolve from the working directory.
COPY configs/ /usr/share/flyby/configs/
WORKDIR /usr/share/flyby
USER 10001:10001
EXPOSE 8080
ENTRYPOINT ["flyby"]
CMD ["serve", "--listen", "0.0.0.0:8080", "--db", "/var/lib/flyby/flyby.db", "--log-format", "json"]
