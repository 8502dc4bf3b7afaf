# Dockerfile -- nbtfd in a container.
#   docker build -f deploy/Dockerfile -t nbtfd .
#   docker run -p 8080:8080 -v nbtf-store:/var/lib/nbtf \
#       -v $PWD/token:/etc/nbtf/token:ro \
#       -e NBTFD_AUTH_TOKEN_FILE=/etc/nbtf/token nbtfd
# The container listens on 0.0.0.0:8080 (its /etc/nbtf/nbtfd.conf, made by
# deploy/container-conf.sh), so it needs a token -- the file named by
# NBTFD_AUTH_TOKEN_FILE or by auth.token_file in a config mounted over
# /etc/nbtf/nbtfd.conf -- or NBTFD_AUTH_INSECURE=1, set on purpose. The
# image sets no NBTFD_* variable: the environment overrides the config
# file, so one set here would override a Kubernetes ConfigMap too.
# The build context is filtered by .dockerignore (no .git, build/ or
# training checkpoints); only the shipped decoders models/*.nbd are copied.
FROM debian:bookworm-slim AS build
RUN apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        build-essential pkg-config libopenexr-dev libpng-dev libjpeg-dev \
        libmicrohttpd-dev libjansson-dev libcurl4-openssl-dev libhiredis-dev ca-certificates \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN make -j"$(nproc)" build/release/bin/nbtfd build/release/bin/nbtf \
    && sh deploy/container-conf.sh < deploy/nbtfd.conf > /src/nbtfd-container.conf

FROM debian:bookworm-slim
RUN apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        libmicrohttpd12 libjansson4 libcurl4 libhiredis0.14 libgomp1 libopenexr-3-1-30 libpng16-16 libjpeg62-turbo curl \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 nbtf && useradd --system --uid 10001 --gid nbtf --home /var/lib/nbtf nbtf \
    && mkdir -p /var/lib/nbtf /usr/local/share/nbtf/models \
    && chown nbtf /var/lib/nbtf
COPY --from=build /src/build/release/bin/nbtfd /src/build/release/bin/nbtf /usr/local/bin/
COPY --from=build /src/models/*.nbd /src/models/*-hplanes.nbh /src/models/demo*.nbtf /usr/local/share/nbtf/models/
COPY --from=build /src/nbtfd-container.conf /etc/nbtf/nbtfd.conf
ENV NBTF_MODELS=/usr/local/share/nbtf/models
USER nbtf
VOLUME /var/lib/nbtf
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=3s CMD curl -fsS http://127.0.0.1:8080/readyz || exit 1
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/nbtfd", "--config", "/etc/nbtf/nbtfd.conf"]
