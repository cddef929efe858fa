# pre-commit install   (then ruff checks every commit; `pre-commit run --all-files` checks the tree)
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff (the config in pyproject.toml)
        entry: ruff check
        language: python
        additional_dependencies: ["ruff>=0.6"]
        types: [python]
