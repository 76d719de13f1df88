# The documentation site: `mkdocs serve` to read it locally, `mkdocs build --strict` to build
# it into site/ (tests/test_docs.py builds it so; a broken link or a missing page fails).
# Needs the `docs` extra: pip install -e ".[docs]". Nothing is fetched at build time or
# when reading: no Google fonts, no social cards.
site_name: mmbench
site_description: Robust multimodal state estimation benchmarks for RL (MetricMM)
docs_dir: docs
site_dir: site
use_directory_urls: false   # the built site opens from file:// as well as from a server
strict: true

# docs/hooks.py writes the CLI reference (from the Typer app) and the results schema (from
# mmbench/results.py) into their pages at build time; it is not a page itself.
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
  __pycache__/

theme:
  name: material
  font: false
  icon:
    logo: material/chart-bell-curve
  palette:
    - scheme: default
      primary: indigo
      accent: indigo
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - content.code.copy

extra_css:
  - css/wrap.css   # code blocks wrap (issue 42: cut at 1280 px on Adding a model)

plugins:
  - search

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Installing as a package: install.md
  - Concepts: concepts.md
  - Suites: suites.md
  - Report and statistics: report.md
  - Probe: probe.md
  - Budgeted adversaries: adversary.md
  - Architecture: architecture.md
  - Adding:
      - A model: adding/model.md
      - A task: adding/task.md
      - A corruption family: adding/corruption.md
  - Fidelity: fidelity.md
  - Benchmarks: benchmarks.md
  - Reference results: reference-results.md
  - Reference:
      - CLI: reference/cli.md
      - Results schema: reference/results.md
  - Development:
      - Mutation testing: mutation.md
