# Dockerfile -- nbtfd in a container.
#   docker build -f deploy/Dockerfile -t nbtfd .
#   docker run -p 8080:8080 -v nbtf-store:/var/lib/nbtf \
#       -v $PWD/token:/etc/nbtf/token:ro nbtfd
# The container listens on 0.0.0.0:8080, so it needs a token (mounted at
# /etc/nbtf/token) unless NBTFD_AUTH_INSECURE=1 is set on purpose.
FROM debian:bookworm-slim AS build
RUN apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        build-essential pkg-config libopenexr-dev libpng-dev libjpeg-dev \
        libmicrohttpd-dev libjansson-dev libcurl4-openssl-dev ca-certificates \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN make -j"$(nproc)" build/release/bin/nbtfd build/release/bin/nbtf

FROM debian:bookworm-slim
RUN apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        libmicrohttpd12 libjansson4 libcurl4 libgomp1 libopenexr-3-1-30 libpng16-16 libjpeg62-turbo curl \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --home /var/lib/nbtf nbtf && mkdir -p /var/lib/nbtf /usr/local/share/nbtf/models \
    && chown nbtf /var/lib/nbtf
COPY --from=build /src/build/release/bin/nbtfd /src/build/release/bin/nbtf /usr/local/bin/
COPY --from=build /src/models/ /usr/local/share/nbtf/models/
COPY deploy/nbtfd.conf /etc/nbtf/nbtfd.conf
ENV NBTF_MODELS=/usr/local/share/nbtf/models \
    NBTFD_LISTEN=0.0.0.0:8080 \
    NBTFD_STORE=/var/lib/nbtf \
    NBTFD_AUTH_TOKEN_FILE=/etc/nbtf/token
USER nbtf
VOLUME /var/lib/nbtf
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=3s CMD curl -fsS http://127.0.0.1:8080/readyz || exit 1
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/nbtfd", "--config", "/etc/nbtf/nbtfd.conf"]
