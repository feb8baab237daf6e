# The API with PostgreSQL:  docker compose -f deploy/compose.yaml up --build
# First admin key: set VLP_BOOTSTRAP_ADMIN_KEY below (>= 24 chars), use it to create real keys, then remove it.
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
      retries: 10
  api:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    environment:
      VLP_DATABASE_URL: postgresql+psycopg://vlp:vlp@db:5432/vlp
      VLP_BOOTSTRAP_ADMIN_KEY: ${VLP_BOOTSTRAP_ADMIN_KEY:-}
      VLP_LOG_JSON: "true"
    ports:
      - "8000:8000"
    depends_on:
      db:
        condition: service_healthy
volumes:
  pgdata:
