site_name: modelgen
site_description: From a Lagrangian to a verified controller header
docs_dir: docs
strict: true
nav:
  - Home: index.md
  - User guide: guide.md
  - Config reference: config.md
  - Python API: api.md
  - Benchmarks: benchmarks.md
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: sphinx
validation:
  links:
    not_found: warn
    anchors: warn
