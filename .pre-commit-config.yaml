# pre-commit install  (then every commit runs these; `make lint` runs the same)
# Local hooks: they use the project's own venv (make setup), nothing is fetched.
repos:
  - repo: local
    hooks:
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format
        language: system
        types: [python]
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --fix
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
      - id: layers
        name: import rules of the layers
        entry: .venv/bin/python -m pytest -q tests/test_layers.py
        language: system
        types: [python]
        pass_filenames: false
