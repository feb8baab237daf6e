# The VLP service. Build from the repository root:  docker build -f deploy/Dockerfile -t vlp-service .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    VLP_HOST=0.0.0.0 VLP_PORT=8000
WORKDIR /srv/vlp
COPY pyproject.toml README.md ./
COPY app ./app
COPY migrations ./migrations
RUN pip install --no-cache-dir -e . && useradd --system --home /srv/vlp vlp && chown -R vlp /srv/vlp
USER vlp
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s CMD python -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)" || exit 1
# `vlp serve` migrates the database first, then serves.
CMD ["vlp", "serve"]
