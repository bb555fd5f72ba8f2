# The checks .ci/run makes, before each commit: pip install pre-commit && pre-commit install
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy mpq_cli
        entry: mypy mpq_cli
        language: system
        pass_filenames: false
        types: [python]
