# The checks `make test` runs before the suite, on each commit (`pre-commit install` once).
# Local hooks: they use the project's own virtualenv (`make test` or `make demo` creates it), so
# the versions are the ones pinned for the project and nothing is fetched at commit time.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types: [python]
      - id: mypy
        name: mypy (planner, sim, mavlink_bridge, dcaswarm)
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types: [python]
