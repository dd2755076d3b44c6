site_name: piezo-hil
site_description: Hysteresis-compensated piezo actuators over CAN
docs_dir: docs
# `mkdocs build --strict -d DIR` (as .ci/run does, into a temporary folder); never into the tree
site_dir: site

theme:
  name: material
  font: false  # no web fonts fetched; the one script loaded from elsewhere is MathJax (below), in the reader's browser
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

extra_javascript:
  # the equations of docs/tuning.md: the build fetches nothing, the reader's browser loads MathJax
  # (without it the LaTeX source shows, readable as it is)
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

hooks:
  - docs/hooks.py  # the CLI reference, stop names, API summary and benchmark tables, generated

exclude_docs: |
  hooks.py
  benchmarks/*.py
  __pycache__/

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true  # an included file that is gone fails the build

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            heading_level: 3
            members_order: source
            docstring_style: sphinx
            show_signature_annotations: true
            separate_signature: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Running on a rig: rig.md
  - Several axes: stage.md
  - Exit codes and stop names: stops.md
  - Command line: cli.md
  - Model file and recordings: files.md
  - CAN contract: contract.md
  - Tuning (Procedures 1 and 2): tuning.md
  - Diagnosis: diagnosis.md
  - Compensation and learning: compensation.md
  - Python API: api.md
  - Benchmarks: benchmarks.md
  - Changelog: changelog.md
