# Image for docker-compose.yml (api, worker and migrate share it).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY solver solver
COPY service service
COPY worker worker
COPY migrations migrations
RUN pip install --no-cache-dir .
ENV PYTHONUNBUFFERED=1
EXPOSE 8000
