"""ttbi study service: study expansion, the SQL store, executors, the REST API and the CLI."""
