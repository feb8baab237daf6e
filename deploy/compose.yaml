# The VLP service with PostgreSQL and Redis: a one-shot migration, then two API replicas.
# Run from the repository root:
#   docker compose -f deploy/compose.yaml up --build -d
#   docker compose -f deploy/compose.yaml ps           # each api replica gets its own free host port
#   docker compose -f deploy/compose.yaml port --index 1 api 8000
#   docker compose -f deploy/compose.yaml up -d --scale api=4
#   docker compose -f deploy/compose.yaml down         # add -v to drop the database volume
# `migrate` runs `vlp db upgrade` once (it takes an advisory lock, so a second run is harmless); the api
# replicas start only after it has succeeded, and `vlp serve` refuses an unmigrated database.
# First admin key: VLP_BOOTSTRAP_ADMIN_KEY='<24+ random characters>' docker compose -f deploy/compose.yaml up -d,
# create real keys with it (`vlp keys create` or the API), then run `up -d` again without it.
# The api replicas sit behind no proxy here: put one in front, or use the Kubernetes manifests (deploy/k8s).

x-vlp-image: &vlp-image
  image: ${VLP_IMAGE:-ghcr.io/vlp-service/vlp-service:0.1.0}
  build:
    context: ..
    dockerfile: deploy/Dockerfile

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: vlp
      POSTGRES_PASSWORD: vlp
      POSTGRES_DB: vlp
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U vlp -d vlp"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  redis:
    image: redis:7
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  migrate:
    <<: *vlp-image
    command: ["vlp", "db", "upgrade"]
    environment:
      VLP_DATABASE_URL: postgresql+psycopg://vlp:vlp@db:5432/vlp
      VLP_LOG_JSON: "true"
    depends_on:
      db:
        condition: service_healthy
    restart: "no"

  api:
    <<: *vlp-image
    command: ["vlp", "serve", "--workers", "2"]
    environment:
      VLP_DATABASE_URL: postgresql+psycopg://vlp:vlp@db:5432/vlp
      VLP_BROKER_URL: redis://redis:6379/0
      VLP_LOG_JSON: "true"
      VLP_BOOTSTRAP_ADMIN_KEY: ${VLP_BOOTSTRAP_ADMIN_KEY:-}
    # container port only: the engine picks a free host port per replica, so the replicas do not clash
    ports:
      - "8000"
    deploy:
      replicas: 2
    depends_on:
      db:
        condition: service_healthy
      redis:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

volumes:
  pgdata:
