# syntax=docker/dockerfile:1
# The VLP service image. Build from the repository root:
#   docker build -f deploy/Dockerfile -t ghcr.io/vlp-service/vlp-service:0.1.0 .
# Runtime dependencies are installed from deploy/requirements.lock (pinned, hash-checked; see deploy/README.md),
# then the service itself (not editable). The image migrates nothing on start: run `vlp db upgrade` as a deploy
# step (compose's `migrate` service, the Kubernetes Job), then `vlp serve`.

# ---- build: a venv with the locked dependencies and the service -----------------------------------------
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_ROOT_USER_ACTION=ignore
RUN python -m venv /opt/vlp
ENV PATH=/opt/vlp/bin:$PATH
WORKDIR /src
COPY deploy/requirements.lock deploy/requirements.lock
RUN pip install --require-hashes --no-deps -r deploy/requirements.lock
COPY pyproject.toml README.md ./
COPY app ./app
RUN pip install --no-deps . && pip check
# the Alembic scripts live beside the venv; VLP_MIGRATIONS_DIR tells app/persistence/migrate.py where (an
# installed package has no repository around it). Compiled now: the runtime filesystem may be read-only.
# The check runs with -P so that it imports the installed package, not /src/app.
COPY migrations /opt/vlp/migrations
ENV VLP_MIGRATIONS_DIR=/opt/vlp/migrations
RUN python -m compileall -q /opt/vlp/migrations \
    && python -P -c "from app.persistence.migrate import MIGRATIONS_DIR as d; assert d.is_dir(), d"

# ---- runtime: the venv only, as an unprivileged user -----------------------------------------------------
FROM python:3.11-slim AS runtime
ENV PATH=/opt/vlp/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
    VLP_HOST=0.0.0.0 VLP_PORT=8000 VLP_MIGRATIONS_DIR=/opt/vlp/migrations
RUN groupadd --system --gid 10001 vlp \
    && useradd --system --uid 10001 --gid 10001 --no-create-home --home-dir /nonexistent \
       --shell /usr/sbin/nologin vlp
COPY --from=build /opt/vlp /opt/vlp
# an empty working directory: Settings reads an optional .env from the working directory
WORKDIR /srv/vlp
USER 10001:10001
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('VLP_PORT', '8000'), timeout=2)"]
CMD ["vlp", "serve", "--workers", "2"]
