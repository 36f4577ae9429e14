# The image of the API and of every worker (docker-compose.yml picks the command).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app

# torch first and pinned to the CPU build, so the rest does not pull a CUDA one.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0

COPY pyproject.toml README.md alembic.ini ./
COPY service ./service
COPY workers ./workers
COPY les_solver ./les_solver
COPY migrations ./migrations
COPY cases ./cases
RUN pip install .

EXPOSE 8000
CMD ["mfbo", "serve", "--host", "0.0.0.0", "--port", "8000"]
