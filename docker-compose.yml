# Distributed deployment: API (uvicorn), Celery workers, Redis, PostgreSQL, a one-shot migration.
# Scale workers with: docker compose up --scale worker=4
# The API requires bearer tokens; create the first one with:
#   docker compose run --rm migrate ttbi token create --name admin --admin
x-ttbi: &ttbi
  build: {context: ., dockerfile: docs/deploy/Dockerfile}
  image: ttbi:latest
  environment: &env
    TTBI_DATABASE_URL: postgresql+psycopg://ttbi:ttbi@postgres:5432/ttbi
    TTBI_BROKER_URL: redis://redis:6379/0
    TTBI_EXECUTOR: celery
    TTBI_AUTH_REQUIRED: "true"
    OMP_NUM_THREADS: "1"  # one case per worker process: no BLAS threads fighting over the cores
  depends_on:
    postgres: {condition: service_healthy}
    redis: {condition: service_healthy}

services:
  postgres:
    image: postgres:16
    environment: {POSTGRES_USER: ttbi, POSTGRES_PASSWORD: ttbi, POSTGRES_DB: ttbi}
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U ttbi -d ttbi"]
      interval: 5s
      retries: 20

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes: [redisdata:/data]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 20

  migrate:
    <<: *ttbi
    command: ["ttbi", "db", "upgrade"]
    restart: "no"

  api:
    <<: *ttbi
    command: ["uvicorn", "--factory", "service.api.app:app_from_env", "--host", "0.0.0.0", "--port", "8000"]
    ports: ["8000:8000"]
    depends_on:
      migrate: {condition: service_completed_successfully}
      redis: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz')"]
      interval: 10s
      retries: 10

  worker:
    <<: *ttbi
    # concurrency defaults to the container's cores (TTBI_WORKERS overrides)
    command: ["celery", "-A", "worker.celery_app:app", "worker", "-Q", "ttbi", "--loglevel=INFO"]
    depends_on:
      migrate: {condition: service_completed_successfully}
      redis: {condition: service_healthy}

volumes:
  pgdata:
  redisdata:
