# pre-commit hooks (issue 18): `pip install pre-commit && pre-commit install`, then every commit
# runs the same lint and type checks as CI (.ci/run).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8  # the ruff of the test extra (ruff --version)
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: local
    hooks:
      # mypy from the project's own environment (the test extra), so that it sees the installed
      # dependencies' types; pyproject's [tool.mypy] says what is checked and how strictly.
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
