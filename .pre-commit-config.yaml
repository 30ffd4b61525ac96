# pre-commit install   (then every commit runs these on the staged files; `make fmt` does the same by hand)
# The ruff revision matches the ruff that `pip install ".[test]"` brings; keep them in step.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff
        args: [--fix]
        files: ^(python|tests|benches)/
      - id: ruff-format
        files: ^(python|tests|benches)/
  - repo: local
    hooks:
      - id: cargo-fmt
        name: cargo fmt
        entry: cargo fmt --all --
        language: system
        types: [rust]
        pass_filenames: false
