# Production-like deployment on one host: PostgreSQL (source of truth), Redis (broker),
# the API, and one worker service per queue. Scale the workers with
#   docker compose up --scale worker-floris=4
# and run the LES workers next to the MPI machines by pointing them at the same
# DATABASE_URL / BROKER_URL (see README, "Production").
x-mfbo: &mfbo
  build: .
  image: windfarm-mfbo:latest
  environment:
    DATABASE_URL: postgresql+psycopg://mfbo:mfbo@postgres:5432/mfbo
    BROKER_URL: redis://redis:6379/0
    OMPI_ALLOW_RUN_AS_ROOT: "1"
    OMPI_ALLOW_RUN_AS_ROOT_CONFIRM: "1"
  volumes:
    - les-runs:/app/var/les_runs
  depends_on:
    postgres:
      condition: service_healthy
    redis:
      condition: service_healthy
  restart: unless-stopped

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: mfbo
      POSTGRES_PASSWORD: mfbo
      POSTGRES_DB: mfbo
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "mfbo", "-d", "mfbo"]
      interval: 5s
      retries: 20

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 20

  migrate:
    <<: *mfbo
    command: ["mfbo", "migrate"]
    restart: "no"

  api:
    <<: *mfbo
    command: ["mfbo", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-migrate"]
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    ports:
      - "8000:8000"

  worker-scheduler:
    <<: *mfbo
    # --beat: the periodic reconcile and harvest passes; keep exactly one replica with it.
    command: ["mfbo", "worker", "--queue", "scheduler", "--concurrency", "2", "--beat"]

  worker-floris:
    <<: *mfbo
    command: ["mfbo", "worker", "--queue", "floris", "--concurrency", "2"]

  worker-les:
    <<: *mfbo
    command: ["mfbo", "worker", "--queue", "les", "--concurrency", "1"]

volumes:
  pgdata:
  les-runs:
