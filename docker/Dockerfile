# One image for every Phalanx process; each container runs exactly one `phalanx <role> ...`
# (the examples are inside the package: `phalanx examples`, `phalanx sim paper_office_motion`):
#   docker run phalanx:latest router ... | world ... | agent ... | operator ... | record ...
# Build from the repository root (any Python 3.11+ base with python3 -m venv):
#   docker build -f docker/Dockerfile -t phalanx:latest .
#   docker build --network host --build-arg BASE=phalanx-base:bookworm -f docker/Dockerfile -t phalanx:latest .
# (the second where no image registry is reachable: docker/build-base.sh makes that base.)
ARG BASE=python:3.11-slim
FROM ${BASE}

ENV PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH
# the dependencies first (a layer that changes only with pyproject.toml), then Phalanx itself
COPY pyproject.toml /tmp/deps/
RUN if [ -f /etc/ssl/certs/ca-certificates.crt ]; then export PIP_CERT=/etc/ssl/certs/ca-certificates.crt; fi \
    && python3 -m venv /opt/venv \
    && mkdir /tmp/deps/phalanx && touch /tmp/deps/phalanx/__init__.py /tmp/deps/README.md /tmp/deps/LICENSE \
    && pip install /tmp/deps && pip uninstall --yes phalanx && rm -rf /tmp/deps
COPY pyproject.toml README.md LICENSE /tmp/src/
COPY phalanx /tmp/src/phalanx
RUN pip install --no-deps /tmp/src \
    && rm -rf /tmp/src \
    && useradd --create-home --uid 1000 --user-group phalanx \
    && mkdir -p /run/phalanx \
    && chown phalanx:phalanx /run/phalanx
WORKDIR /home/phalanx
USER phalanx

ENTRYPOINT ["phalanx"]
CMD ["--help"]
