# syntax=docker/dockerfile:1
# Image for docker-compose.yml (api, worker and migrate share it). Build from the repository root:
#   docker build -f docs/deploy/Dockerfile -t ttbi .
# The base image, pinned by digest (docs/operations.md, "Pinning images"); another with
#   docker build --build-arg PYTHON_IMAGE=python:3.11-slim@sha256:<digest> ...
ARG PYTHON_IMAGE=python:3.11-slim@sha256:0dd364ba7e10242f07755449e3a3d0e35f9efd987952737b90def6709ab0c5ce
FROM ${PYTHON_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMP_NUM_THREADS=1 \
    NUMBA_CACHE_DIR=/var/cache/ttbi/numba \
    MPLCONFIGDIR=/home/ttbi/.cache/matplotlib

# First the build backend, at a hashed pin (an isolated build would fetch whatever setuptools is newest).
COPY docs/deploy/build-requirements.txt /tmp/build-requirements.txt
RUN pip install --require-hashes --no-deps -r /tmp/build-requirements.txt

# Then the dependency layer: rebuilt only when pyproject.toml or the pins change, not on a code change. Runtime
# dependencies only (no [dev]), at exactly the versions CI tested (docs/deploy/constraints.txt), from the lock that
# lists each of them with its files' hashes (docs/deploy/requirements.lock): pip refuses any file whose hash is not
# there, and --no-deps installs nothing that the lock does not list.
WORKDIR /app
COPY pyproject.toml ./
COPY docs/deploy/constraints.txt /tmp/constraints.txt
COPY docs/deploy/requirements.lock /tmp/requirements.lock
RUN pip install --require-hashes --no-deps -r /tmp/requirements.lock -c /tmp/constraints.txt

# The source, then the package itself without touching the dependencies.
COPY README.md ./
COPY solver solver
COPY service service
COPY worker worker
COPY migrations migrations
RUN pip install --no-deps --no-build-isolation . && rm -rf /app/build /app/*.egg-info

# Not root: Celery refuses to be trusted as root and a compromised case runner should own nothing.
# /var/cache/ttbi/numba: the solver kernel's compiled code, a volume in compose that the migrate job fills once per
# release (`ttbi warm-up`; a new named volume starts as a copy of this empty, ttbi-owned directory).
RUN useradd --create-home --home-dir /home/ttbi --uid 10001 --user-group --shell /usr/sbin/nologin ttbi \
 && mkdir -p /home/ttbi/.cache/matplotlib /var/cache/ttbi/numba \
 && chown -R ttbi:ttbi /home/ttbi /var/cache/ttbi
USER ttbi
WORKDIR /home/ttbi

EXPOSE 8000 9808
CMD ["ttbi", "--help"]
