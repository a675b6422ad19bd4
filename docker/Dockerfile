# One image for every Phalanx process; each container runs exactly one of them:
#   docker run phalanx router ... | world ... | agent ... | operator ... | record ...
# Build from the repository root:  docker build -f docker/Dockerfile -t phalanx:latest .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /opt/phalanx
COPY pyproject.toml README.md ./
COPY phalanx ./phalanx
COPY examples ./examples
RUN pip install . && useradd --create-home --uid 1000 phalanx
USER phalanx

# The one command line: every process is `phalanx <role> ...`.
ENTRYPOINT ["phalanx"]
CMD ["--help"]
