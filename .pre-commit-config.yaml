# pre-commit install: before each commit, ruff's lint and formatter (the same version and
# rules as .ci/run); a commit whose files ruff reformats stops so the change can be looked at
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8  # the version pinned in pyproject.toml's test extra
    hooks:
      - id: ruff-check
      - id: ruff-format
