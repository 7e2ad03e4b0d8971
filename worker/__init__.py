"""ttbi Celery worker: a thin task around service.runner.run_case."""
